# Figure 7: axis-aligned filtering (AAF, README Method M8) with the seed paper's
# fixed window, uniform M_p = 1, 1.5, 2.8 cached samples per pixel against
# covariance-guided AAF (M_1 = 1, Mbar_2 = 0.5: 1.5 per pixel on average, the
# stage-1 window heuristic H_Omega allocating the extra half), on a scene with
# many contacts. Claim: the adaptive run has the lowest RMSE (paper: 0.0391
# against 0.0398 / 0.0397 / 0.0396) at about the time of uniform M_p = 2.8
# (equal samples: M_p = 1.5; equal time: M_p = 2.8). The same-seed runs share
# their stage-1 samples and filter picks, so they are compared paired
# (scripts/check_claims.py, fig7).
name: fig7_aaf
scene: boxes_room
resolution: [128, 128]
seeds: 16
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]
executor: {type: local, workers: 1}   # serial runs: the claim is at equal time, and two runs sharing 2 cores time each other
runs:
  - method: aaf
    mode: fixed
    mp: [1.0, 1.5, 2.8]
    radius: 5
  - method: aaf_adaptive
    sampler: covariance
    m1: 1
    mbar2: 0.5
    radius: 5
quick: {seeds: 16, resolution: [64, 64], paths: 4, reference: {spp: 2048}}
