"""The paper's Tables I (success rate), II (retrieval steps on the same successful cases) and III
(accumulated displacement, cm), as printed, for reports that put a run beside them.

The paper's ± is not defined in its text; it reads like a std over repeated runs.
"""

from __future__ import annotations

PAPER_COLUMNS = ("kitchen", "desk", "food", "sundries")
# per metric and method: (mean, ±) for each column of PAPER_COLUMNS, as printed
PAPER_ROWS = {
    "success_rate": {
        "wo-dp": "0.72 0.038 0.79 0.041 0.73 0.032 0.81 0.037", "wo-ga": "0.64 0.046 0.66 0.041 0.62 0.037 0.69 0.045",
        "wo-rb": "0.23 0.080 0.30 0.074 0.19 0.079 0.33 0.081", "wo-pr": "0.65 0.043 0.68 0.046 0.64 0.045 0.66 0.039",
        "rd-gnn": "0.30 0.086 0.33 0.085 0.25 0.097 0.25 0.091", "safepicking": "0.37 0.085 0.42 0.078 0.34 0.081 0.35 0.077",
        "ours": "0.79 0.024 0.84 0.028 0.76 0.029 0.83 0.026"},
    "steps_common": {
        "wo-dp": "5.21 0.66 4.75 0.71 5.13 0.62 5.62 0.67", "wo-ga": "4.31 0.84 5.02 0.69 5.29 0.75 4.96 0.79",
        "wo-rb": "7.95 1.13 7.72 1.09 7.91 1.21 7.75 1.08", "wo-pr": "5.08 1.08 4.86 1.11 5.72 1.07 5.4 1.14",
        "rd-gnn": "7.41 1.38 7.83 1.27 7.56 1.32 6.67 1.43", "safepicking": "7.85 1.52 7.57 1.49 7.73 1.45 7.24 1.56",
        "ours": "4.11 0.52 4.61 0.43 4.95 0.54 4.51 0.49"},
    "displacement_cm": {
        "wo-dp": "9.44 0.86 8.81 0.94 9.63 0.90 9.58 0.91", "wo-ga": "19.21 1.14 16.67 1.27 17.15 1.08 18.70 1.19",
        "wo-rb": "27.33 2.74 24.96 2.45 28.21 3.07 25.78 2.51", "wo-pr": "18.24 1.02 14.09 0.95 16.93 1.24 17.71 1.16",
        "rd-gnn": "23.49 1.71 23.57 1.96 26.78 1.85 28.14 1.43", "safepicking": "21.54 1.68 17.69 1.72 23.26 1.42 22.76 1.59",
        "ours": "6.57 0.77 5.89 0.64 6.21 0.79 6.04 0.73"},
}
# metric -> method -> scenario -> (mean, ±)
PAPER = {metric: {m: {sc: tuple(map(float, row.split()[2 * k:2 * k + 2])) for k, sc in enumerate(PAPER_COLUMNS)}
                  for m, row in rows.items()} for metric, rows in PAPER_ROWS.items()}


def paper_cell(metric: str, method: str, scenario: str) -> str:
    v = PAPER.get(metric, {}).get(method, {}).get(scenario)
    return "–" if v is None else f"{v[0]:.2f} ± {v[1]:.2f}"
