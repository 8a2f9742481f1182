"""Cut the slice of ../shared/reference/ that tests/data/reference/ ships (see PROVENANCE.md there).

Every third sun state of each table, with only the columns the tests read, so that a clone without
../shared still checks skytool against the original implementations' values. Run from the repository
root: python tests/data/make_reference_slice.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "reference"
OUT = Path(__file__).resolve().parent / "reference"
TABLES = {
    "hosek_wilkie/reference_rgb.npz": ("turbidity", "albedo", "solar_elevation_deg"),
    "hosek_wilkie/reference_solar_radiance.npz": ("turbidity", "albedo", "solar_elevation_deg"),
    "preetham/reference.npz": ("turbidity", "solar_elevation_deg"),
}


def main() -> None:
    for name, state_keys in TABLES.items():
        with np.load(SHARED / name) as d:
            table = {k: d[k] for k in d.files}
        keys = np.stack([table[k] for k in state_keys], axis=1)
        states = np.unique(keys, axis=0)
        keep = np.zeros(keys.shape[0], dtype=bool)
        for state in states[::3]:
            keep |= np.all(keys == state, axis=1)
        n = keys.shape[0]
        sliced = {k: (v[keep] if v.ndim and v.shape[0] == n else v) for k, v in table.items()}
        target = OUT / name
        target.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(target, **sliced)
        print(f"{target}: {int(keep.sum())} of {n} rows ({len(states[::3])} of {len(states)} sun states)")


if __name__ == "__main__":
    main()
