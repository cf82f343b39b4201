# Figure 4: M_1 + Mbar_2 = 8 with M_1 = 1 .. 7 (covariance sampler, N_2 = 512).
# Claim: time grows with M_1; variance is not monotone and differs little,
# so M_1 = 1 is the default.
name: fig4_m1_sweep
scene: cornell_box
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
executor: {type: local, workers: 1}   # serial runs: the claim is about times, and two runs sharing 2 cores time each other
runs:
  - method: adaptive
    sampler: covariance
    sweep: zip                  # pairs the lists: (1, 7), (2, 6), ..., (7, 1)
    m1: [1, 2, 3, 4, 5, 6, 7]
    mbar2: [7, 6, 5, 4, 3, 2, 1]
    n1: 16
    n2: 512
quick: {seeds: 6, resolution: [48, 48], n2: 256, reference: {spp: 2048}}
