"""Index layout of the compiled plant: parameter vector, state vectors, input and output rows.

The numba kernels read plain float64 arrays; these module-level integer constants are compile-time
constants there. Only the model package uses them.
"""
from __future__ import annotations

# ---- parameter vector P -------------------------------------------------------------------
_P_NAMES = (
    # geometry (m, rad)
    "R1A", "R1B", "R2A", "R2B", "RD", "LTIP", "LIMIT",
    # cable
    "EA", "T0", "LS1", "LS2", "LSD", "BETA_S", "BETA_D",
    # motor and drive
    "KT", "KE", "RES", "IND", "JM", "TAUC", "BVISC", "OMS", "VBUS", "IMAX", "KPI", "KII",
    # inertias and link
    "JW", "JPL", "IA", "ML", "LC", "IXX", "IYY", "IZZ", "MPAY", "G",
    # spring
    "SPA", "SPB", "SPK", "SPFI",
    # bearings (Eq. 18)
    "BD_W", "BD_P", "BD_L", "BCOEF",
    # Eq. 17 transmission-loss scale (1 = the paper's formula)
    "TL_SCALE",
    # end stops
    "KSTOP", "CSTOP",
    # nonlinear stiffness table spacing (rad per table step) for pitch and yaw moments
    "TAB_DP", "TAB_DY",
    # real-drive imperfections (effects/motor_stribeck_friction.py ... transmission_backlash.py):
    # Stribeck excess (N m) and velocity (rad/s) at the motors; direction-dependent Coulomb levels
    # (N m) right +/-, left +/-; cogging sin/cos amplitudes (N m) right, left and periods per
    # revolution; drive gains right, left (adjacent: GAIN_L = GAIN_R + 1); motor viscous friction
    # (N m s/rad); link viscous damping pitch, yaw (N m s/rad); backlash half play at the motor
    # (rad) and its flank-change torque (N m, rigid structure)
    "STR_EXC", "STR_V", "DIR_PR", "DIR_NR", "DIR_PL", "DIR_NL", "COG_SR", "COG_CR", "COG_SL", "COG_CL",
    "COG_N", "GAIN_R", "GAIN_L", "MVISC", "LVISC_P", "LVISC_Y", "BL_HALF", "BL_FLANK",
    # effect switches (1.0 on, 0.0 off)
    "F_ROTOR", "F_COMPL", "F_NONLIN", "F_SLACK", "F_TLOSS", "F_BEAR", "F_MFRIC", "F_ELEC", "F_LIMITS",
    # F_REAL: any real-drive imperfection on (gates their whole block in the right-hand sides)
    "F_REAL", "F_STRIB", "F_DIRFR", "F_COG", "F_BACKLASH",
)
for _i, _n in enumerate(_P_NAMES):
    globals()[_n] = _i
NP = len(_P_NAMES)
P_INDEX = {n: i for i, n in enumerate(_P_NAMES)}

# ---- flexible state (22) --------------------------------------------------------------------
# positions: motor right/left, winch#2 right/left, pulley#1/#2, pitch, yaw; then the 8 rates;
# motor currents (A), PI integrator states (A s), accumulated input work and dissipated energy (J)
X_MR, X_ML, X_WR, X_WL, X_P1, X_P2, X_PITCH, X_YAW = range(8)
NQ_FLEX = 8
X_I_FLEX = 16
X_Z_FLEX = 18
X_WIN_FLEX = 20
X_WDISS_FLEX = 21
NX_FLEX = 22

# ---- rigid state (10) -----------------------------------------------------------------------
# pitch, yaw, their rates, currents, integrators, work accumulators
R_PITCH, R_YAW, R_DPITCH, R_DYAW = range(4)
X_I_RIGID = 4
X_Z_RIGID = 6
X_WIN_RIGID = 8
X_WDISS_RIGID = 9
NX_RIGID = 10

# ---- input row U (per sample, held) ---------------------------------------------------------
U_CMD_R, U_CMD_L, U_ENABLED, U_EXT_PITCH, U_EXT_YAW, U_EXT_MR, U_EXT_ML = range(7)
NU = 7

# ---- output row Y (per sample) --------------------------------------------------------------
OUTPUT_NAMES = (
    "shoulder_pitch/position", "shoulder_pitch/velocity", "shoulder_pitch/effort",
    "shoulder_yaw/position", "shoulder_yaw/velocity", "shoulder_yaw/effort",
    "motor_right/position", "motor_right/velocity", "motor_right/effort",
    "motor_left/position", "motor_left/velocity", "motor_left/effort",
    "motor_right/current", "motor_left/current",
    "motor_right/voltage", "motor_left/voltage",
    "winch_right/position", "winch_left/position",
    "pulley_1/position", "pulley_2/position",
    "stage1_right/tension_difference", "stage1_left/tension_difference",
    "stage2_right/tension_difference", "stage2_left/tension_difference",
    "energy/input_work", "energy/dissipated",
)
NY = len(OUTPUT_NAMES)
Y_INDEX = {n: i for i, n in enumerate(OUTPUT_NAMES)}
(Y_PITCH, Y_DPITCH, Y_TPITCH, Y_YAW, Y_DYAW, Y_TYAW,
 Y_MR, Y_DMR, Y_TMR, Y_ML, Y_DML, Y_TML,
 Y_IR, Y_IL, Y_VR, Y_VL, Y_WR, Y_WL, Y_P1, Y_P2,
 Y_S1R, Y_S1L, Y_S2R, Y_S2L, Y_WIN, Y_WDISS) = range(NY)
