"""A simulated CiA 402 torque drive pair on a CANopen bus, backed by the shoulder plant (no rclpy).

Contract (what the ``canopen`` backend can rely on): each motor is one CANopen node (default node ids
1 = motor_right, 2 = motor_left) with the object dictionary of the shipped EDS
``msg_config/canopen/cia402_torque_drive.eds`` (device type 0x00020192, a CiA 402 drive). It boots
(boot-up message 0x700+id) to NMT PRE-OPERATIONAL with the CiA 402 state *Switch on disabled*;
answers SDO on 0x600+id / 0x580+id; produces heartbeat on 0x700+id at 0x1017 ms (0 = off, the
default); obeys NMT start / stop / pre-operational / reset node / reset communication (a reset
sends the boot-up again and returns the object dictionary to the EDS values: application objects
too on reset node, the communication objects 0x1000-0x1FFF on reset communication). PDOs run only
in NMT OPERATIONAL. Default mapping (the EDS): RPDO1 (0x200+id) = 0x6040 controlword (u16) +
0x6071 target torque (i16, per mille of 0x6076 motor rated torque, mN m); TPDO1 (0x180+id) =
0x6041 statusword (u16) + 0x6077 torque actual (i16, per mille of rated); TPDO2 (0x280+id) = 0x6064
position actual (i32, encoder counts, 0x608F increments per motor revolution) + 0x606C velocity
actual (i32, counts/s); transmission type 1 (synchronous, every SYNC) for all; the master may remap
by SDO in PRE-OPERATIONAL (the drive re-reads its PDO configuration on NMT start). The cycle is
driven by SYNC (COB-ID 0x1005, default 0x80): on each SYNC the drive pair latches the latest RPDO
of each drive, runs ONE plant step of ``dt_s`` under the resulting motor currents and then sends
each drive's TPDOs with the measurement at the end of that step (so a set-point sent before SYNC k
is seen in the TPDOs that follow SYNC k, as the emulator's lockstep: one write, one step, one
sample). Motor current = target torque / 1000 * rated torque (N m) / K_t, limited by 0x6072 max
torque (per mille); torque acts only in *Operation enabled* with 0x6060 modes of operation = 10
(cyclic synchronous torque, the one mode 0x6502 advertises); in every other state, mode or NMT
state the drive's current is zero. Faults: an EMCY (0x80+id) with the CiA 402 error code (0x603F,
e.g. 0x2310 over-current) and 0x1001 error register, the state *Fault* (statusword bit 3), zero
torque; a rising edge of controlword bit 7 resets it (EMCY 0x0000 sent) when the cause is gone.
"""
