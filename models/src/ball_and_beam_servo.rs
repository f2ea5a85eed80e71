//! The ball and beam with its servo's actuator as states (6 states, 1 control).

robust_core::model! {
    /// The ball and beam of [`crate::BallAndBeam`] whose beam reference passes through the
    /// servo's transport delay and first-order lag, both carried as states.
    ///
    /// States: ball position `x`, ball velocity `xdot`, beam angle `theta` and rate
    /// `thetadot` (as in `ball-and-beam`), the servo's lagged reference `theta_r` (what the
    /// beam's position loop tracks) and the delayed command `theta_d` (what enters the lag).
    /// Control: the commanded reference `theta_cmd`.
    ///
    /// `theta_d' = (theta_cmd - theta_d) / t_delay`, `theta_r' = (theta_d - theta_r) / tau`,
    /// and the ball and beam of `ball-and-beam` with `theta_ref = theta_r`:
    ///
    /// `x'' = (m x theta'^2 - b1 x' - b2 m g cos(theta) tanh(x' / v_eps) - m g sin(theta)) / (I / r^2 + m)`,
    /// `theta'' = wn^2 (theta_r - theta) - 2 zeta wn theta'`.
    ///
    /// The transport delay `e^(-s t_delay)` is approximated by the first-order lag
    /// `1 / (1 + s t_delay)`. With explicit Euler and a step `dt = t_delay` it is exact: the
    /// step gives `theta_d,k+1 = theta_cmd,k`, the one-period delay of a sampled servo (a
    /// first-order Pade state has its discrete pole at -1 there, and folding the delay into
    /// the lag, `1 / (1 + s (tau + t_delay))`, loses the dead time; `docs/learning.md`
    /// measures the three). The defaults are the paper-like plant's servo (`--plant paper`
    /// of `ball-and-beam`): `tau = 0.05 s`, a delay of one 0.02 s control period. The other
    /// parameters and their sources are `ball-and-beam`'s.
    pub struct BallAndBeamServo {
        state x "m",
        state xdot "m/s",
        state theta "rad",
        state thetadot "rad/s",
        state theta_r "rad",
        state theta_d "rad",
        control theta_cmd "rad",
        /// Ball mass.
        param m_ball = 0.064 "kg",
        /// Ball radius.
        param r_ball = 0.0127 "m",
        /// Ball moment of inertia about its centre (solid sphere, 2/5 m r^2).
        param i_ball = 4.129024e-6 "kg m^2",
        /// Viscous friction coefficient of the ball on the beam.
        param b1 = 0.01 "N s/m",
        /// Dry (rolling) friction coefficient of the ball on the beam.
        param b2 = 0.005 "",
        /// Velocity scale of the smooth sign `tanh(xdot / v_eps)` of the dry friction.
        param v_eps = 0.01 "m/s",
        /// Natural frequency of the position-controlled servo.
        param wn = 15.0 "rad/s",
        /// Damping ratio of the position-controlled servo.
        param zeta = 0.7 "",
        /// Gravitational acceleration.
        param g = 9.81 "m/s^2",
        /// Time constant of the servo's first-order lag on the reference.
        param tau = 0.05 "s",
        /// Transport delay of the reference (approximated by a lag of this time constant).
        param t_delay = 0.02 "s",
    }
    dynamics {
        let weight = m_ball * g;
        let dry = b2 * weight * theta.cos() * (xdot / v_eps).tanh();
        let effective_mass = i_ball / (r_ball * r_ball) + m_ball;
        let xddot = (m_ball * x * thetadot * thetadot - b1 * xdot - dry - weight * theta.sin())
            / effective_mass;
        let thetaddot = wn * wn * (theta_r - theta) - 2.0 * zeta * wn * thetadot;
        let theta_r_dot = (theta_d - theta_r) / tau;
        let theta_d_dot = (theta_cmd - theta_d) / t_delay;
        [xdot, xddot, thetadot, thetaddot, theta_r_dot, theta_d_dot]
    }
}
