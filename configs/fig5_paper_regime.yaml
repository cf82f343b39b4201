# Figure 5 in the seed paper's regime: as configs/fig5_samplers.yaml, with the
# reconstruction rate scaled so that N / (P M_p) matches the paper's 512x512,
# N = 512: N = N_2 = 32 at 128x128. N_1 = 16 stays (a per-pixel estimate).
# Claim: covariance < geometric < contrast < entropy < SURE = uniform (RMSE).
name: fig5_paper_regime
scene: boxes_room
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
runs:
  - method: ilfr
    mp: 8
    n: 32
  - method: adaptive
    sampler: covariance
    m1: 1
    n1: 16
    mbar2: 7
    n2: 32
    pool: true
  - method: adaptive            # one stage 1 per seed serves all four samplers
    sampler: [contrast, entropy, sure, geometric]
    m1: 16
    n1: 16
    mbar2: 8
    n2: 32
    pool: false
  - method: adaptive            # the caption's setting: M_1 = 1, Mbar_2 = 7, pooled like covariance
    sampler: [contrast, entropy, sure, geometric]
    m1: 1
    n1: 16
    mbar2: 7
    n2: 32
    pool: true
quick: {seeds: 6, resolution: [64, 64], n: 128, n2: 128, reference: {spp: 2048}}
