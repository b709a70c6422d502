"""Controllers: driver, power management, torque allocation and braking blend (and, later, stability control)."""
