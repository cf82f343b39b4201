# Figure 4's time part on a quiet machine: the points of configs/fig4_m1_sweep.yaml
# (M_1 + Mbar_2 = 8, M_1 = 1 .. 7, covariance sampler, N_2 = 512), fewer seeds,
# run serially and seed-major with nothing else on the machine.
# Claim: time grows with M_1. (fig4_m1_sweep's 16 seeds carry the error part;
# its times were confounded by load beside the sweep: results/README.md.)
name: fig4_time
scene: cornell_box
resolution: [128, 128]
seeds: 6
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, rmse]
executor: {type: local, workers: 1}   # serial: two runs sharing 2 cores time each other
runs:
  - method: adaptive
    sampler: covariance
    sweep: zip                  # pairs the lists: (1, 7), (2, 6), ..., (7, 1)
    m1: [1, 2, 3, 4, 5, 6, 7]
    mbar2: [7, 6, 5, 4, 3, 2, 1]
    n1: 16
    n2: 512
quick: {seeds: 6, resolution: [48, 48], n2: 256, reference: {spp: 2048}}
