"""The retrieval directions every layer shares: the probe grid of the labels, the solver's
fallbacks and the motions of the SafePicking baseline."""

from __future__ import annotations

import numpy as np

# A chosen direction counts as right when its disturbance, the direction score's exponent -log(score)
# (summed translation above the floor / 5 cm + rotation above the floor / 30 deg), is within this of the
# best probed direction's: 0.2 is 1 cm of extra summed translation. The direction predictor's training
# metric and the evaluator's direction check both use it (DESIGN.md section 5).
DIRECTION_TOLERANCE = 0.2


def hemisphere_directions(q: int = 9) -> np.ndarray:
    """(q,3) unit retrieval directions: straight up first, then rings at 45 deg and horizontal.

    q = 1 + 2k: k azimuths at 45 deg elevation, k azimuths (offset by half a step) horizontal.
    """
    if q < 1 or (q - 1) % 2:
        raise ValueError(f"direction count {q} must be 1 + 2k (up, k tilted, k horizontal)")
    k = (q - 1) // 2
    out = [np.array([0.0, 0.0, 1.0])]
    for ring, (elev, offset) in enumerate([(np.pi / 4, 0.0), (0.0, 0.5)]):
        for a in range(k):
            az = 2 * np.pi * (a + offset) / k
            out.append(np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)]))
    return np.stack(out)
