# Figure 3: uniform ILFR at M_p = 1, 4, 5 (N = 512) against adaptive ILFR with
# the covariance sampler (M_1 = 1, N_1 = 16, Mbar_2 = 3, N_2 = 512, pooled: M = 4).
# Claim: adaptive has lower variance than uniform at equal M (4) and at equal
# time (5); its mean heuristic map (images/*.heuristic.png) predicts the variance map.
name: fig3_uniform_vs_adaptive
scene: cornell_box
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
executor: {type: local, workers: 1}   # serial runs: equal time (M = 5) is a claim about times, and two runs sharing 2 cores time each other
runs:
  - method: ilfr
    mp: [1, 4, 5]
    n: 512
  - method: adaptive
    sampler: covariance
    m1: 1
    n1: 16
    mbar2: 3
    n2: 512
    pool: true
quick: {seeds: 8, resolution: [64, 64], n: 256, n2: 256, reference: {spp: 2048}}
