"""Indirect light path reuse: ILFR disks, the pass-2 disk query, reconstruction matrices."""
