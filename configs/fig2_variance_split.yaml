# Figure 2 (README, Method M3): the variance of ILFR splits into a variance
# term and a covariance term. (a) M_p = 1, N = 128; (b) M_p = 16, N = 128
# (variance-term dominated); (c) M_p = 1, N = 1024 (covariance-term dominated).
# Claim: Var(a) ~ Var(b) + Var(c), read off images/*.exr (variance layer) and
# plots/variance_maps.png; variance_maps also stores V, C and the prediction.
# N runs over 4 values per M_p so that scripts/check_claims.py can measure the
# split from the N-scaling Var(N) = V/N + C (README, Method M3) instead of
# trusting the model's s_k^2.
name: fig2_variance_split
scene: cornell_box
resolution: [128, 128]
seeds: 16                       # the paper used 256 independent renders; 16 fit the 2-core machine
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
runs:
  - method: ilfr
    mp: [1, 16]
    n: [32, 128, 512, 1024]
    variance_maps: true
quick: {seeds: 8, resolution: [48, 48], reference: {spp: 2048}}
