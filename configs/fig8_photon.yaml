# Figure 8 (seed paper Sect. 4.6): photon mapping with final gathering, 512 gather rays per pixel and
# 1 or 2 emitted photons per pixel (ppp), against adaptive ILFR with the covariance sampler at M = 4
# (M_1 = 1, N_1 = 16, Mbar_2 = 3, pooled; N_2 = 512 reconstruction rays), at comparable time.
# Claim: ILFR adaptive avoids the artifacts photon reuse leaves at contacts and corners, i.e. a lower
# error in the contact mask (pixels whose pass-1 z_min is below 3 % of the scene diagonal,
# reuse_torch/harness/masks.py). Beside it, our experiment: the covariance heuristic H_p of the photon
# reuse matrix allocating photon mapping's gather rays (same total N x P), gather_sampler: covariance.
name: fig8_photon
scene: cornell_box
resolution: [128, 128]
seeds: 8                        # 16 take about an hour on 2 cores (a photon run with 512 gather rays is ~55 s)
reference: {method: path, spp: 4096, seed: 1000}
metrics: [rmse_indirect, rmse_indirect_contact, rmse, rmse_contact, relmse_indirect]
runs:
  - method: photon
    ppp: [1, 2]
    n: 512
  - method: photon
    ppp: 2
    n: 512
    gather_sampler: covariance
    n1: 32
    floor: 64
  - method: adaptive
    sampler: covariance
    m1: 1
    n1: 16
    mbar2: 3
    n2: 512
    pool: true
quick: {seeds: 8, resolution: [32, 32], reference: {spp: 8192}}
