"""Preprocessing tracks into a dataset directory, and the torch Dataset that loads it.

- :func:`preprocess` (:mod:`pip_native.data.preprocessing`): a :class:`~pip_native.io.Tracks` table -> a dataset
  directory of memory-mappable ``.npy`` arrays and a ``manifest.json`` (layout in :mod:`pip_native.data.format`);
- :class:`PiPDataset` (:mod:`pip_native.data.dataset`): a ``torch.utils.data.Dataset`` over one split of it,
  with the vectorised ``collate`` building a :class:`~pip_native.data.batch.Batch`;
- :mod:`pip_native.data.synthetic`: synthetic highway traffic in the NGSIM ``.txt`` layout (benchmarks, tests).

torch is imported only when :class:`PiPDataset` is first used.
"""

from .format import FORMAT_VERSION, read_manifest
from .preprocessing import preprocess

__all__ = ["preprocess", "PiPDataset", "read_manifest", "FORMAT_VERSION"]


def __getattr__(name):
    if name == "PiPDataset":
        from .dataset import PiPDataset

        return PiPDataset
    raise AttributeError(f"module 'pip_native.data' has no attribute {name!r}")
