"""Deterministic ``.npz`` bytes: the same arrays always give the same file.

``np.savez`` stamps each member with the current time, so two saves of one model differ byte for byte
and DVC would see a new artifact on every identical run. Here every member gets a fixed timestamp;
``np.load`` reads the result as any ``.npz`` (``allow_pickle=False`` is enough: no objects).
"""
from __future__ import annotations

import io
import zipfile

import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """The ``.npz`` of ``arrays`` (members in sorted name order, fixed timestamps, deflated)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            value = np.asarray(arrays[name])
            if value.dtype == object:
                raise ValueError(f"npz member {name!r}: object arrays are not saved (no pickles)")
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, value, allow_pickle=False)
    return buf.getvalue()
