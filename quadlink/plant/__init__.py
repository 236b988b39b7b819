"""The paper's quadrotor (Eq. 6-9: rotor level, batched RK4) and its disturbances (Eq. 67-68,
wind, unknown payload), flown by ``quadlink sim`` and by sitl_mock's vehicles."""
