# Figure 2 (README, Method M3): the variance of ILFR splits into a variance
# term and a covariance term. (a) M_p = 1, N = 128; (b) M_p = 16, N = 128
# (variance-term dominated); (c) M_p = 1, N = 1024 (covariance-term dominated).
# Claim: Var(a) ~ Var(b) + Var(c), read off images/*.exr (variance layer) and
# plots/variance_maps.png; variance_maps also stores V, C and the prediction.
name: fig2_variance_split
scene: cornell_box
resolution: [128, 128]
seeds: 32                       # the paper used 256 independent renders
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
runs:
  - method: ilfr
    sweep: zip
    mp: [1, 16, 1]
    n: [128, 128, 1024]
    variance_maps: true
quick: {seeds: 8, resolution: [48, 48], reference: {spp: 2048}}
