"""Physical constants the laws' callers need (the laws themselves are model-free)."""

GRAVITY = 9.81  # m/s^2, as in the paper's Section 4
