"""Indirect light path reuse: the cached samples, the ILFR disks and their query, the reuse matrices.

One concept per module, each importing only those above it in this list:

- :mod:`.buffers`: float64 inputs at the numba seam; CSR rows from capped per-ray scratch;
- :mod:`.morton`: the Morton order of points, in which the exact queries run (speed only);
- :mod:`.wide_bvh`: the disk BVH collapsed 4 wide, for the native AVX walk (``native/disk_walk.c``);
- :mod:`.bvh`: the disk BVH and its traversal (query step 1), native or numba;
- :mod:`.segment_query`: every disk a segment crosses (the shrink step of the radii);
- :mod:`.disk_query`: the pass-2 disk query, steps 1-6 (README, Method M6);
- :mod:`.radii`: the disk radii, KNN and shrink (README, Method M6);
- :mod:`.samples`: the pass-1 samples (:class:`~.samples.IndirectSamples`);
- :mod:`.disks`: samples + radii + BVH (:class:`~.disks.Disks`);
- :mod:`.matrices`: the pixel reuse matrices A, B, the image A psi / N_s and the
  variance split (README, Methods M2-M4), rows grouped over windows (M8);
- :mod:`.aaf_filter`: the AAF filter's tap weights, random picks, the separable
  image and the filter as reuse matrices (README, Method M8);
- :mod:`.pixel_terms`: a pixel's terms from its reconstruction entries (README, Methods M2-M4);
- :mod:`.pixel_fold`: the pass-2 disk query fused with the fold of its weights
  into the per-pixel terms, one parallel pass per block of pixels.

Array types at the seams. The geometric core is numba over numpy: every
function of :mod:`.bvh`, :mod:`.disk_query` and :mod:`.radii` takes numpy
arrays or CPU torch tensors (converted once, without a copy where possible,
to C-contiguous float64 by :func:`.buffers.as_f64`) and returns numpy arrays
(:class:`~.bvh.DiskBVH`, :class:`~.disk_query.DiskQueryResult`, radii).
:class:`~.samples.IndirectSamples`, :class:`~.disks.Disks` and
:class:`~.matrices.ReuseMatrices` hold numpy arrays, and
:func:`~.matrices.aggregate_pixels` and the fused per-pixel reductions
(``ReuseMatrices.pixel_terms``, ``apply``, ``heuristic``, ``variance_terms``)
take and return numpy. Torch appears where the code is linear algebra on the
whole matrix: ``ReuseMatrices.csr`` and ``channel_csr`` return torch sparse
CSR [P, M] float64 tensors, and ``apply_torch`` takes psi as numpy or torch
and returns a torch tensor [P, 3]. Around this package, rays live in torch
(camera, tracer, :mod:`reuse_torch.sampling`); the integrators hand them to
the query as ``tensor.numpy()`` views and keep the reconstruction's results
in numpy until the film turns them into torch image layers.
"""
