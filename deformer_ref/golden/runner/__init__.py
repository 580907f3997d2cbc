"""Running cases against a backend: check and verify (commands), loading and calling a backend
(backends), the tolerance table, the float32 rounding backend and calibration."""
