# A tiny experiment (a minute or less on 2 cores): uniform ILFR at M_p = 1 and 4
# against two-stage adaptive ILFR with the uniform and covariance samplers.
#   .venv/bin/reuse-torch run configs/example_tiny.yaml          # -> results/tiny/
#   .venv/bin/reuse-torch run configs/example_tiny.yaml --quick  # -> results/tiny_quick/
name: tiny
scene: cornell_box
resolution: [32, 32]
seeds: 3
reference: {method: path, spp: 256, seed: 1000}
metrics: [rmse_indirect, relmse_indirect, rmse, relmse]   # the indirect layer is what the methods differ in
executor: {type: local, workers: 2}
runs:
  - method: ilfr
    mp: [1, 4]
    n: 32
  - method: adaptive
    sampler: [uniform, covariance]   # one stage 1 per seed serves both samplers
    m1: 1
    n1: 16
    mbar2: 3
    n2: 32
    pool: true
quick: {seeds: 2, resolution: [16, 16], n: 16, n2: 16, reference: {spp: 64}}
