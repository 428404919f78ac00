"""What the solvers should find: the theory the KMC and the master equation are checked against.

- :mod:`kinetic.theory.mean_field` -- the mean-field stationary profile (the master equation's
  fixed point, paper Eqs. (4) and (12)) and the step profile it tends to as x -> 0;
- :mod:`kinetic.theory.exact_law` -- the exact stationary law of the particle chain at finite
  plane capacity L (a product measure);
- :mod:`kinetic.theory.linear_noise` -- the system-size expansion about the mean field: the
  covariances and the 1/L correction of the mean, in time and at stationarity.

Their public names are exported by :mod:`kinetic` itself.
"""
