# Figure 6: recursive filtering (16 gather rays) x adaptive sampling, N = 512.
# Claim: adaptive alone has the lowest RMSE; recursive filtering smooths noise
# but adds bias; the two are orthogonal.
name: fig6_recursive
scene: staircase
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
runs:
  - method: ilfr
    mp: 8
    n: 512
    recursive_passes: [0, 1]
  - method: adaptive
    sampler: covariance
    m1: 1
    mbar2: 7
    n2: 512
    recursive_passes: [0, 1]
quick: {seeds: 6, resolution: [64, 64], n: 256, n2: 256, reference: {spp: 2048}}
