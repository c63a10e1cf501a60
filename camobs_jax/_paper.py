"""The paper's constants, in one place (section 4, eqs 26-29).

Everything that simulates the paper's setting imports these. The paper gives no
observer gains and no scene points (its four points are random); the points below
are the fixed scene this toolkit uses for the paper's experiments."""

IMAGE_SIZE = (780, 582)                   # px, section 4
INTRINSICS = (710.0, 700.0, 390.0, 290.0)  # fx, fy, u0, v0 (px), eq 26
GUESS = (500.0, 510.0, 400.0, 300.0)       # initial fx, fy, u0, v0 (px), eq 28
FPS = 30.0                                 # frames per second
DURATION = 10.0                            # s, the length of Figs 3-6

# Eq 27: ωx = 0.07 sin 0.8t, ωy = 0.12 sin 1.6t, ωz = 0 (rad/s, t in s).
OMEGA_AMPLITUDE = (0.07, 0.12)             # rad/s
OMEGA_FREQUENCY = (0.8, 1.6)               # rad/s (angular frequency)

# Four static points in the camera frame at t = 0 (m); they satisfy Assumption 1
# and stay in the 780x582 image for the whole eq 27 motion.
POINTS = ((-0.3, 0.2, 3.0), (0.4, -0.1, 2.5), (0.1, 0.35, 4.0), (-0.2, -0.3, 3.5))

# Experiment 1: variance 0.1 px² on x of points 1, 3 and y of points 2, 4, then a
# "linear filter" the paper does not specify (ours: 5 Hz, see LowPassFilter).
EXP1_VARIANCE = 0.1                        # px²
EXP1_FILTER_HZ = 5.0                       # Hz (our choice)
# Experiment 2: one frame of Gaussian noise of std 3 px at t = 6 s.
EXP2_TIME = 6.0                            # s
EXP2_STD = 3.0                             # px
# Experiment 3 (eq 29): fx, fy, u0, v0 each grow by 6 px/s from 6 s to 10 s; run to
# 14 s so that the claim about the end of the ramp can be checked.
RAMP_START, RAMP_STOP, RAMP_RATE = 6.0, 10.0, 6.0   # s, s, px/s
EXP3_DURATION = 14.0                       # s
