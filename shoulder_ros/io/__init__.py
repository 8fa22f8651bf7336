"""Recordings on disk: rosbag2 bags (sqlite3, mcap) and CSV, read and written with rosbags.

Used by the recorder node and by the analysis alike (DESIGN.md section 1, layer io); no rclpy.
"""
