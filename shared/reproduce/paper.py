"""The paper's Table I and II (Lu et al., RA-L 2020), as data: what each of our cells is printed beside.

Figures are percentages (SPL and success) per room type in the paper's order, then the paper's own
Average; `PAPER[mode][split][label]` with mode "done" (Table I) or "no_done" (Table II). Copied from
the paper's text (../shared/paper/); rows the paper did not report for a split are absent.
"""

from __future__ import annotations

ROOMS = ("kitchen", "living_room", "bedroom", "bathroom")  # the paper's column order
Figures = dict[str, tuple[float, float]]  # room type or "average" -> (SPL %, success %)


def _row(*values: float) -> Figures:
    """Ten numbers as the paper prints them: SPL, success per room type, then the Average's."""
    pairs = list(zip(values[0::2], values[1::2], strict=True))
    return dict(zip((*ROOMS, "average"), pairs, strict=True))


KNOWN, UNSEEN, UNSEEN_TARGETS = (
    "known_scenes_known_targets",
    "unseen_scenes_known_targets",
    "unseen_scenes_unseen_targets",
)

PAPER: dict[str, dict[str, dict[str, Figures]]] = {
    "done": {
        KNOWN: {
            "Random": _row(0.67, 4.82, 0.49, 2.6, 0.66, 3.38, 1.14, 7.79, 0.74, 4.65),
            "Baseline": _row(57, 99.367, 54.1, 89.82, 66.2, 99.253, 52.3, 99.2, 57.4, 96.91),
            "GCN": _row(55.05, 97.781, 51.5, 86.54, 65.74, 97.734, 53.79, 95.55, 56.52, 94.40),
            "Ours (w/o context)": _row(57.87, 96.48, 50.12, 86.95, 62.71, 99.02, 53.68, 99.44, 56.09, 95.47),
            "Ours (GT)": _row(57.7, 98.979, 51.3, 86.16, 64.4, 98.5, 53, 99.32, 56.6, 95.74),
        },
        UNSEEN: {
            "Random": _row(1.08, 8.41, 0.74, 4.14, 0.62, 3.32, 1.28, 8.92, 0.93, 6.2),
            "Human": _row(26.676, 91.866, 28.726, 89, 33.13, 96.666, 24.024, 97, 28.139, 93.633),
            "Baseline": _row(4, 18.314, 3.8, 19.68, 0.5, 4.33, 5, 26.32, 3.325, 17.16),
            "GCN": _row(5.38, 19.668, 3.2, 15, 1.52, 7.506, 7.14, 27.2, 4.31, 17.35),
            "Ours": _row(17.56, 61.314, 12.8, 44.84, 8.04, 30.12, 15.02, 56.58, 13.355, 48.21),
            "Ours (spatial)": _row(18.28, 62.866, 12.62, 44.42, 7.66, 29.718, 15.52, 56.52, 13.52, 48.381),
            "Ours (w/o context)": _row(16.32, 53.418, 9.4, 39.62, 6.86, 28.292, 13.92, 55.04, 11.625, 44.1),
            "Ours (GT)": _row(20, 58.488, 17.6, 49.9, 17.68, 48.986, 20.34, 66.06, 18.91, 55.86),
            "Ours (LSTM_3layers)": _row(19.1, 51.994, 17.36, 44.34, 7.78, 25.134, 17.42, 59.82, 15.415, 45.322),
            "Ours (GT) @ 0.25m": _row(15.88, 53.274, 13.86, 42.9, 7.08, 28.372, 17.22, 56.96, 13.51, 45.3765),
            "Ours (GT) @ 0.1m": _row(13.72, 46.498, 11.2, 37.85, 6.9, 23.812, 15.56, 51.24, 11.845, 39.85),
            "Ours (GT & w/o context)": _row(22.12, 64.53, 13.32, 39.68, 11.28, 38.32, 22.34, 71.16, 17.27, 53.42),
            "Ours (GT & spatial)": _row(21.18, 59.978, 18.26, 59.98, 16.76, 49.854, 20.38, 64.3, 19.145, 58.53),
        },
        UNSEEN_TARGETS: {
            "Baseline": _row(5.34, 18.14, 3.16, 18, 1.925, 8.75, 1.64, 9.414, 3.02, 13.58),
            "GCN": _row(5.1, 16.36, 2.4, 14.52, 1.725, 6.115, 1.84, 11.814, 2.77, 12.2),
            "Ours": _row(4.7, 31.068, 12.38, 37.026, 3.82, 21.626, 10.28, 49.48, 7.79, 34.80),
            "Ours (spatial)": _row(5.7, 33.52, 13.02, 38.308, 3.54, 20.024, 14.36, 67.92, 9.15, 39.943),
            "Ours (w/o context)": _row(4.7, 24.132, 2.76, 14.626, 3.92, 18.374, 15.24, 72.68, 6.655, 32.453),
            "Ours (GT)": _row(12.42, 52.374, 15.76, 46.548, 12.56, 42.934, 11.7, 50.04, 13.11, 47.97),
            "Ours (LSTM_3layers)": _row(15.5, 49.882, 13.3, 45.774, 10.16, 31.386, 11.68, 37.4, 12.66, 41.115),
            "Ours (GT) @ 0.25m": _row(8.36, 42.534, 10.74, 40.158, 10.94, 38.134, 9.38, 32.64, 9.855, 38.3665),
            "Ours (GT) @ 0.1m": _row(10.8, 42.534, 10.475, 41.4325, 8.28, 27.334, 9.42, 34.8, 9.74375, 36.525125),
            "Ours (GT & w/o context)": _row(17.26, 46.266, 3.56, 20.492, 9.18, 30.586, 20.14, 72.72, 12.54, 42.52),
            "Ours (GT & spatial)": _row(12.6, 55.492, 17.76, 50.5, 11.08, 37.654, 17.76, 59.6, 14.80, 50.81),
        },
    },
    "no_done": {
        UNSEEN: {
            "GCN": _row(27.32, 59.65, 12.58, 34.72, 10.48, 40.052, 32.58, 68.74, 20.74, 50.7905),
            "Ours": _row(42.74, 81.152, 28.92, 66.24, 25.14, 63.534, 44.56, 74.68, 35.34, 71.4015),
            "Ours (GT)": _row(45.62, 78.6, 33.72, 69.92, 35.08, 63.812, 46.26, 74.94, 40.17, 71.818),
            "Ours (LSTM_3layers)": _row(45.2, 78.58, 32.92, 72.34, 19.94, 44.30, 45.52, 74.7, 35.9, 67.48),
        },
        UNSEEN_TARGETS: {
            "GCN": _row(27.9, 59.104, 12.6, 34.36, 10.82, 39.986, 32.36, 67.86, 20.92, 50.3275),
            "Ours": _row(25.42, 70.426, 34.96, 62.694, 14.62, 51.572, 40.78, 75.08, 28.945, 64.943),
            "Ours (GT)": _row(39.92, 81.172, 35.8, 64.478, 29.54, 59.386, 43, 72.72, 37.065, 69.439),
            "Ours (LSTM_3layers)": _row(43.28, 80.6, 34.82, 68.81, 24.98, 57.36, 45.56, 73.76, 37.16, 70.13),
        },
    },
}

# The order rows are listed in: the paper's, then rows only this reproduction has.
PAPER_ORDER = (
    "Random", "Human", "Baseline", "GCN", "Ours", "Ours (spatial)", "Ours (w/o context)", "Ours (GT)",
    "Ours (LSTM_3layers)", "Ours (GT) @ 0.25m", "Ours (GT) @ 0.1m", "Ours (GT & w/o context)",
    "Ours (GT & spatial)",
)  # fmt: skip
