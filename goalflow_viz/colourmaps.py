"""Colour maps in numpy, colour-bar images, legends and a PCA false-colour image. Pure functions, no I/O.

Rerun has no scalar-to-colour mapping for points (rerun#4409), so every coloured cloud is coloured here.
Colours are (N, 3) uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Piecewise-linear anchors, sampled from matplotlib's maps at evenly spaced positions.
_ANCHORS: dict[str, np.ndarray] = {
    "viridis": np.array(
        [[68, 1, 84], [71, 44, 122], [59, 82, 139], [44, 114, 142], [33, 145, 140], [39, 173, 129],
         [92, 200, 99], [170, 220, 50], [253, 231, 37]], dtype=np.float64),
    # Moreland's diverging map; the goal-score figures of the GoalFlow README use it (blue low, red high).
    "coolwarm": np.array(
        [[59, 76, 192], [141, 176, 254], [221, 221, 221], [244, 152, 122], [180, 4, 38]], dtype=np.float64),
    "gray": np.array([[0, 0, 0], [255, 255, 255]], dtype=np.float64),
}
# Mikhailov's polynomial fit of Google's Turbo (https://gist.github.com/mikhailov-work/0d177465a8151eb6ede1768d51d476c7).
_TURBO_COEFFS = np.array(
    [
        [0.13572138, 4.61539260, -42.66032258, 132.13108234, -152.94239396, 59.28637943],
        [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604],
        [0.10667330, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973],
    ]
)
COLOURMAPS: tuple[str, ...] = ("turbo", *_ANCHORS)


@dataclass(frozen=True)
class ValueRange:
    """The range a colour map spans, and the range the data actually has.

    Attributes:
        low / high: the values mapped to the first / last colour (data outside is clipped).
        data_min / data_max: the finite extremes of the data.
    """

    low: float
    high: float
    data_min: float
    data_max: float


def value_range(values: np.ndarray, lower_percentile: float = 0.0, upper_percentile: float = 100.0) -> ValueRange:
    """The colour range of `values` (any shape): percentiles of the finite values (0/100 = min/max).

    A log-softmax score over thousands of points has a long tail of very negative values; a lower percentile
    keeps the colours for the part of the map that matters, and the legend states what was clipped.
    """
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return ValueRange(0.0, 1.0, float("nan"), float("nan"))
    low, high = np.percentile(finite, [lower_percentile, upper_percentile])
    if high <= low:
        high = low + 1e-6
    return ValueRange(float(low), float(high), float(finite.min()), float(finite.max()))


def normalize(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """(...) float64 in [0, 1]: (values - low) / (high - low), clipped; NaN becomes 0."""
    span = high - low if high > low else 1.0
    out = (np.asarray(values, dtype=np.float64) - low) / span
    return np.clip(np.nan_to_num(out, nan=0.0), 0.0, 1.0)


def colourmap_unit(t: np.ndarray, name: str) -> np.ndarray:
    """(..., 3) uint8 colours of positions `t` in [0, 1] along colour map `name` (see COLOURMAPS)."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    if name == "turbo":
        powers = t[..., None] ** np.arange(6)  # (..., 6)
        rgb = np.clip(powers @ _TURBO_COEFFS.T, 0.0, 1.0) * 255.0
    elif name in _ANCHORS:
        anchors = _ANCHORS[name]
        positions = np.linspace(0.0, 1.0, len(anchors))
        rgb = np.stack([np.interp(t, positions, anchors[:, c]) for c in range(3)], axis=-1)
    else:
        raise ValueError(f"unknown colour map {name!r}; expected one of {', '.join(COLOURMAPS)}")
    return np.round(rgb).astype(np.uint8)


def apply_colourmap(values: np.ndarray, name: str, low: float, high: float) -> np.ndarray:
    """(..., 3) uint8 colours of `values` with `low` -> the first colour and `high` -> the last."""
    return colourmap_unit(normalize(values, low, high), name)


def colourbar_image(name: str, height: int = 256, width: int = 24) -> np.ndarray:
    """(height, width, 3) uint8 vertical colour bar, the high end at the top (row 0)."""
    t = np.linspace(1.0, 0.0, height)
    column = colourmap_unit(t, name)  # (height, 3)
    return np.repeat(column[:, None, :], width, axis=1)


def legend_markdown(title: str, name: str, span: ValueRange, meaning: str) -> str:
    """A short markdown legend: colour map, the mapped range and the data's range."""
    clipped = ""
    if np.isfinite(span.data_min) and (span.data_min < span.low or span.data_max > span.high):
        clipped = "\n\nValues outside the mapped range are clipped to its end colours (data: "
        clipped += f"{span.data_min:.4g} .. {span.data_max:.4g})."
    return (
        f"### {title}\n\n{meaning}\n\n"
        f"- colour map: **{name}** (low at the bottom of the bar, high at the top)\n"
        f"- low colour = **{span.low:.4g}**\n- high colour = **{span.high:.4g}**{clipped}\n"
    )


def pca_false_colour(feature_chw: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: each pixel's C-vector projected on the first three principal components over all pixels.

    Each component is min-max scaled to [0, 255] independently; with fewer than three components of variance the
    remaining channels are 0.
    """
    feature_chw = np.asarray(feature_chw, dtype=np.float64)
    if feature_chw.ndim != 3:
        raise ValueError(f"feature must be (C, H, W), got shape {feature_chw.shape}")
    C, H, W = feature_chw.shape
    pixels = feature_chw.reshape(C, H * W).T  # (HW, C)
    centred = pixels - pixels.mean(axis=0, keepdims=True)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)  # vt: (min(HW, C), C)
    components = centred @ vt[:3].T  # (HW, k<=3)
    out = np.zeros((H * W, 3), dtype=np.float64)
    for k in range(components.shape[1]):
        col = components[:, k]
        span = col.max() - col.min()
        if span > 1e-12:
            out[:, k] = (col - col.min()) / span
    return np.round(out * 255.0).astype(np.uint8).reshape(H, W, 3)


def colour_values(values: np.ndarray, name: str, lower_percentile: float = 0.0) -> tuple[np.ndarray, ValueRange]:
    """(N,) values -> ((N, 3) uint8 colours of map `name` over `value_range(values, lower_percentile)`, that range):
    how both viewers colour a score cloud, so one value has one colour in each."""
    span = value_range(values, lower_percentile=lower_percentile)
    return apply_colourmap(values, name, span.low, span.high), span
