"""State estimation generated from the plant: the extended Kalman filter (:mod:`~derive.estimator.ekf`,
its math; :mod:`~derive.estimator.codegen`, its C and Python files)."""
