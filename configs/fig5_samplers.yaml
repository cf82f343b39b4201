# Figure 5: the samplers side by side at N_2 = 512 with the seed paper's fair
# settings (README, Method M7, fair comparisons; paper Sect. 4.3): covariance with M_1 = 1, N_1 = 16,
# stage 1 pooled, Mbar_2 = 7; the image-space baselines with M_1 = 16, stage 1
# not pooled, Mbar_2 = 8; uniform ILFR at M_p = 8 as the baseline.
# Paper's RMSE order: covariance < geometric < contrast < entropy < SURE = uniform.
# The paper's text gives the baselines M_1 = 16, its Fig. 5 caption M_1 = 1,
# Mbar_2 = 7: both are run (the second group), told apart by m1 in the tables.
name: fig5_samplers
scene: boxes_room
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
runs:
  - method: ilfr
    mp: 8
    n: 512
  - method: adaptive
    sampler: covariance
    m1: 1
    n1: 16
    mbar2: 7
    n2: 512
    pool: true
  - method: adaptive            # one stage 1 per seed serves all four samplers
    sampler: [contrast, entropy, sure, geometric]
    m1: 16
    n1: 16
    mbar2: 8
    n2: 512
    pool: false
  - method: adaptive            # the caption's setting: M_1 = 1, Mbar_2 = 7, pooled like covariance
    sampler: [contrast, entropy, sure, geometric]
    m1: 1
    n1: 16
    mbar2: 7
    n2: 512
    pool: true
quick: {seeds: 6, resolution: [64, 64], n: 256, n2: 256, reference: {spp: 2048}}
