"""Layout of the simulator's state vector (SI units, radians).

    u, v, w        body velocity relative to the ground, m/s
    p, q, r        body rates, rad/s
    phi, theta, psi  Euler angles, rad (ψ is integrated unwrapped; wrapped only for output)
    north, east    position, m; altitude up, m
    thrust         motor thrust, N (lags the throttle)
    servos         left aileron, right aileron, rudder, elevator, rad (trailing edge down +)
    eta, eta_dot   modal coordinates and rates, X_ETA .. X_ETA + n_modes, then the rates
"""
X_U, X_V, X_W, X_P, X_Q, X_R, X_PHI, X_THETA, X_PSI, X_NORTH, X_EAST, X_ALT, X_THRUST = range(13)
X_LH, X_RH, X_RUDDER, X_ELEVATOR = range(13, 17)
X_ETA = 17


def state_size(n_modes: int) -> int:
    return X_ETA + 2 * n_modes
