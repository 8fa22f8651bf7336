"""Simulated devices: the plant stepped with its sensors (:mod:`.device`), the in-process emulator
backend (:mod:`.emulator`), and a device's stepping against a master's set-points (:mod:`.device_sync`)."""
