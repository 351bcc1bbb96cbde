model: ogden
parameters:
  mu:
  - 670833.8157414459
  - -2826.9558337922294
  alpha:
  - 1.2327361645913917
  - -8.999247176653482
units:
  mu: Pa
  alpha: '1'
standard_errors:
  mu:
  - 24936.26609500922
  - 1988.6205826014339
  alpha:
  - 0.05409867390181103
  - 0.8770302404766438
w_safe_j_m3: 369571.4247503653
w_safe:
  stretch: 2.0
  mode: uniaxial
  rule: W in uniaxial tension at stretch 2
shear_modulus_pa: 426200.7897005486
fit:
  residuals: relative
  starts: 24
  rms_relative_error:
    uniaxial: 0.010199085163642315
data:
  source: soft_tube_gym/tensile/data/synthetic_mullins_uniaxial.csv
  sha256: 500bc083c8fcafba72feee911b07ef0a1e9502b78537629fdb812a0a80fc47c1
  points: 30
reach_in_default_tube:
  lam_t: 1.983203492844337
  lam_z: 0.7803119527199203
  pressure_pa: 55790.73224228008
  limit_point_first: false
  reached: true
damage:
  r: 2.002597166021392
  m_j_m3: 303273.99387785164
  beta: 0.09331234964367105
  standard_errors:
    r: 0.003968928019554823
    m_j_m3: 3340.6813947365936
    beta: 0.004346231994278754
  rms_relative_error:
    uniaxial: 0.009750550350349234
  virgin_rms_relative_error:
    uniaxial: 0.6434745475376615
  points: 93
