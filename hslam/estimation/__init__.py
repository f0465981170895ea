"""The global estimator: ``ekf`` (the submap-pose EKF) and ``loops`` (loop detection and closing)."""
