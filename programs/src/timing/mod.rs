//! Time parameterization of joint paths under velocity and acceleration limits.
