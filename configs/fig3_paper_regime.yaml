# Figure 3 in the seed paper's regime (issue: the quick and full configs sit in
# another regime). Expected reconstruction rays per disk per pixel scale as
# N / (P M_p); the paper rendered 512x512 with N = 512, so at 128x128 (P / 16)
# the same ratio needs N = 32 (uniform N and the adaptive N_2). The heuristic
# pass keeps the paper's N_1 = 16 rays per pixel: it estimates H_p per pixel,
# which depends on the rays of that pixel, not on P.
# Same claims as configs/fig3_uniform_vs_adaptive.yaml.
name: fig3_paper_regime
scene: cornell_box
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
executor: {type: local, workers: 1}   # serial runs: equal time (M = 5) is a claim about times
runs:
  - method: ilfr
    mp: [1, 4, 5]
    n: 32
  - method: adaptive
    sampler: covariance
    m1: 1
    n1: 16
    mbar2: 3
    n2: 32
    pool: true
quick: {seeds: 8, resolution: [64, 64], n: 128, n2: 128, reference: {spp: 2048}}
