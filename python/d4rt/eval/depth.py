"""Video-depth metrics following the MonST3R / CUT3R video-depth evaluation
(``eval/video_depth/tools.py::depth_evaluation`` and ``eval_depth.py``).

One alignment is fitted over the whole stacked sequence (all frames' valid pixels at
once), then AbsRel, SqRel, RMSE, log-RMSE and δ<1.25^k are computed over the same pixels.
Depths are in ground-truth units (metres); errors are unit-less except RMSE / SqRel.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from d4rt.eval._checks import as_float_array, same_shape

PRECISIONS = ("reference", "float64")
"""``reference``: each step in the dtype torch gives it in CUT3R's code, from the input
dtypes (s·pred and pred² in pred's dtype, the rest in the promotion of pred and gt; with
float32 inputs everything is float32); ``float64``: both inputs cast to float64 first."""

ALIGNMENTS = ("scale", "scale&shift", "median", "lstsq", "lstsq_scale", "l1", "l1_scale", "none")
"""``scale`` and ``scale&shift`` reproduce CUT3R's ``align_with_scale`` (S) and
``align_with_lad2`` (SS); ``median`` is its default branch; ``lstsq`` its exact
least-squares scale&shift; ``lstsq_scale``, ``l1`` and ``l1_scale`` are exact fits we add;
``none`` is metric depth."""


@dataclass(frozen=True)
class DepthPreset:
    """Per-dataset protocol: valid gt range ``0 < d < max_depth`` (``d > 0`` when None) and
    an optional clip of the aligned prediction to ``<= post_clip_max``."""

    max_depth: float | None
    post_clip_max: float | None = None


PRESETS = {
    "sintel": DepthPreset(max_depth=70.0, post_clip_max=70.0),
    "bonn": DepthPreset(max_depth=70.0),
    "kitti": DepthPreset(max_depth=None),
}


def valid_mask(gt: np.ndarray, max_depth: float | None) -> np.ndarray:
    """Valid ground truth: finite and 0 < d (< max_depth when given), strict."""
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(gt) & (gt > 0)
        if max_depth is not None:
            ok &= gt < max_depth
    return ok


def lower_median(x: np.ndarray) -> float:
    """``torch.median`` semantics, used by the reference: the lower of the two middle
    values for an even count (numpy's median averages them)."""
    k = (len(x) - 1) // 2
    return float(np.partition(x, k)[k])


def _scale_irls(p: np.ndarray, g: np.ndarray) -> float:
    """CUT3R ``eval/video_depth/tools.py::depth_evaluation`` (``align_with_scale``):
    s0 = mean(g)/mean(p), 10 Weiszfeld (IRLS-L1) steps s ← Σ w p g / Σ w p²,
    w = 1 / (|s p − g| + 1e-8), then s = max(s, 1e-3). Each step in torch's dtype: the
    means in their own dtypes, s·p and p² in p's dtype, the rest promoted. w reaches 1e8,
    so the result depends on rounding, and even on summation order (see docs/eval.md)."""
    work = np.result_type(p, g).type
    s = work(np.mean(g)) / work(np.mean(p))
    for _ in range(10):
        w = 1.0 / (np.abs(p.dtype.type(s) * p - g) + 1e-8)
        s = np.sum(w * p * g) / np.sum(w * (p * p))
    return float(np.maximum(s, work(1e-3)))


class _L1Oracle:
    """Exact loss Σ|s p + t − g| and its (sub)gradient (Σ sign(r) p, Σ sign(r)) at (s, t),
    without a full pass over the pixels at every call.

    Around a centre (s0, t0) a pixel's residual moves by |Δs p + Δt| ≤ (|Δs| + |Δt|)(|p|+1),
    so pixels with |r0| / (|p| + 1) > D keep their sign while |Δs| + |Δt| < D. Their sums
    are cached; only the pixels in the band (the ``band`` fraction with the smallest
    normalised residual) are recomputed. When the drift reaches D the centre moves (one full
    pass). Residuals are formed as the reference does, ((s·p) + t) − g in the input dtypes
    (s, t cast to p's dtype), and D is reduced by a bound on their rounding error, so every
    sign is the one the reference computes; the sums are exact up to summation order.
    """

    def __init__(self, p: np.ndarray, g: np.ndarray, band: float = 0.1):
        self.p, self.g, self.band = p, g, band
        self.s0 = self.t0 = None

    def _residual(self, s: float, t: float, p: np.ndarray, g: np.ndarray) -> np.ndarray:
        as_p = self.p.dtype.type
        return (as_p(s) * p + as_p(t)) - g

    def _center(self, s: float, t: float) -> None:
        r = self._residual(s, t, self.p, self.g)
        q = np.abs(r) / (np.abs(self.p) + 1.0)
        k = min(len(q) - 1, int(self.band * len(q)))
        edge = float(np.partition(q, k)[k])
        rounding = 4 * np.finfo(r.dtype).eps * (abs(s) + abs(t) + float(np.abs(self.g).max()))
        self.reach = edge - rounding
        inside = q <= edge
        pos, neg = (r > 0) & ~inside, (r < 0) & ~inside
        self.n = float(pos.sum() - neg.sum())
        self.sp = float(self.p[pos].sum(dtype=np.float64) - self.p[neg].sum(dtype=np.float64))
        self.sg = float(self.g[pos].sum(dtype=np.float64) - self.g[neg].sum(dtype=np.float64))
        self.bp, self.bg = self.p[inside], self.g[inside]
        self.s0, self.t0 = s, t

    def __call__(self, s: float, t: float) -> tuple[float, float, float]:
        if self.s0 is None or (abs(s - self.s0) + abs(t - self.t0) >= self.reach
                               and (s, t) != (self.s0, self.t0)):
            self._center(s, t)
        rb = self._residual(s, t, self.bp, self.bg)
        sgn = np.sign(rb)
        loss = s * self.sp + t * self.n - self.sg + float(np.abs(rb).sum(dtype=np.float64))
        grad_s = self.sp + float(sgn @ self.bp.astype(np.float64))
        return loss, grad_s, self.n + float(sgn.sum(dtype=np.float64))


def _scale_shift_adam(p, g, lr: float = 1e-4, max_iters: int = 1000, tol: float = 1e-6):
    """CUT3R ``eval/video_depth/tools.py::absolute_value_scaling2`` (``align_with_lad2``):
    minimise Σ|s p + t − g| with ``torch.optim.Adam`` (β = (0.9, 0.999), eps = 1e-8) from
    s = median(g)/median(p) (lower medians), t = 0, at most ``max_iters`` steps of ``lr``,
    stopping when |previous loss − loss| < ``tol``. Not a converged fit: with lr 1e-4 each
    parameter moves at most ~0.1 in 1000 steps.

    Arithmetic as the reference: s, t, their gradients and Adam's moments in p's dtype
    (torch casts the gradients to the parameters' dtype), the updates in torch's operation
    order (``lerp``, ``mul``/``addcmul``, ``sqrt``/``div``/``add``, ``addcdiv``), the loss and the
    stopping test in the promoted dtype. Loss and gradient sums come from :class:`_L1Oracle`
    (exact signs; sums accurate to summation order)."""
    f = p.dtype.type
    work = np.result_type(p, g).type
    params = np.array([float(work(lower_median(g)) / work(lower_median(p))), 0.0], dtype=f)
    oracle = _L1Oracle(p, g)
    m, v = np.zeros(2, dtype=f), np.zeros(2, dtype=f)
    b1, b2, eps = 0.9, 0.999, 1e-8
    prev = None
    for step in range(1, max_iters + 1):
        loss, grad_s, grad_t = oracle(float(params[0]), float(params[1]))
        loss = work(loss)
        grad = np.array([grad_s, grad_t], dtype=f)
        m = m + f(1 - b1) * (grad - m)
        v = v * f(b2) + f(1 - b2) * grad * grad
        denom = np.sqrt(v) / f(np.sqrt(1 - b2**step)) + f(eps)
        params = params + f(-lr / (1 - b1**step)) * m / denom
        if prev is not None and abs(prev - loss) < tol:
            break
        prev = loss
    return float(params[0]), float(params[1])


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Smallest v with Σ_{values<=v} w >= Σ w / 2 (a minimiser of Σ w |x − v|)."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def _l1_scale_shift(p: np.ndarray, g: np.ndarray, iters: int = 200) -> tuple[float, float]:
    """Exact least-absolute-deviations fit of s p + t to g. For a fixed s the best t is
    median(g − s p) and h(s) = min_t Σ|s p + t − g| is convex in s, so s is found by
    bracketing then golden-section search to relative precision ~1e-12."""

    def h(s):
        r = g - s * p
        return np.sum(np.abs(r - np.median(r)))

    s0 = float(np.median(g) / np.median(p))
    step = max(abs(s0), 1e-6)
    lo, hi = s0 - step, s0 + step
    while h(lo) < h(s0):
        lo -= 2 * (s0 - lo)
    while h(hi) < h(s0):
        hi += 2 * (hi - s0)
    ratio = (np.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    hc, hd = h(c), h(d)
    for _ in range(iters):
        if b - a <= 1e-12 * max(1.0, abs(a) + abs(b)):
            break
        if hc <= hd:
            b, d, hd = d, c, hc
            c = b - ratio * (b - a)
            hc = h(c)
        else:
            a, c, hc = c, d, hd
            d = a + ratio * (b - a)
            hd = h(d)
    s = 0.5 * (a + b)
    return s, float(np.median(g - s * p))


def _as_depth(x, name: str, precision: str, ndim=None) -> np.ndarray:
    """``x`` as a float array: float32 stays float32 under ``reference`` precision (the
    dtype the reference's torch code would see), anything else becomes float64."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "reference" and getattr(x, "dtype", None) == np.float32:
        a = np.asarray(x)
        if ndim is not None and a.ndim != ndim:
            raise ValueError(f"{name} must have ndim {ndim}, got shape {a.shape}")
        return a
    return as_float_array(x, name, ndim=ndim)


_REFERENCE_FITS = ("scale", "scale&shift", "median", "lstsq", "none")


def fit_alignment(pred, gt, method: str, precision: str = "reference") -> tuple[float, float]:
    """Fit ``gt ≈ s · pred + t`` over 1-D arrays of valid pixels; returns ``(s, t)``.

    Methods (see :data:`ALIGNMENTS`): ``scale`` CUT3R IRLS-L1 scale (S); ``scale&shift``
    CUT3R Adam L1 scale&shift (SS, 1000 steps, lr 1e-4, from the median ratio);
    ``median`` s = median(g)/median(p) (lower medians, as ``torch.median``);
    ``lstsq`` least squares of (s, t) (``np.linalg.lstsq``, as CUT3R);
    ``lstsq_scale`` s = Σpg/Σp²; ``l1`` exact L1 (s, t); ``l1_scale`` exact L1 scale,
    the |p|-weighted median of g/p; ``none`` (1, 0).

    ``precision`` (see :data:`PRECISIONS`): ``reference`` runs CUT3R's fits in the dtypes
    its torch code uses for these inputs (float32 predictions stay float32); ``float64``
    casts first. Our own exact fits always run in float64. With no pixel: (1, 0) for
    ``none``, (0, 0) for ``lstsq`` (numpy's empty solution, as the reference), (NaN, 0)
    otherwise (the reference's means and medians of nothing are NaN).
    """
    p = _as_depth(pred, "pred", precision, ndim=1)
    g = _as_depth(gt, "gt", precision, ndim=1)
    same_shape(p, g, "pred", "gt")
    if method not in ALIGNMENTS:
        raise ValueError(f"method must be one of {ALIGNMENTS}, got {method!r}")
    if method not in _REFERENCE_FITS:
        p, g = p.astype(np.float64), g.astype(np.float64)
    if method == "none":
        return 1.0, 0.0
    if method == "lstsq":
        a = np.stack([p, np.ones_like(p)], axis=1)
        (s, t), *_ = np.linalg.lstsq(a, g, rcond=None)
        return float(s), float(t)
    if len(p) == 0:
        return float("nan"), 0.0
    if method == "scale":
        return _scale_irls(p, g), 0.0
    if method == "scale&shift":
        return _scale_shift_adam(p, g)
    if method == "median":
        work = np.result_type(p, g).type
        return float(work(lower_median(g)) / work(lower_median(p))), 0.0
    if method == "lstsq_scale":
        return float(np.sum(p * g) / np.sum(p * p)), 0.0
    if method == "l1":
        return _l1_scale_shift(p, g)
    nz = p != 0
    return _weighted_median(g[nz] / p[nz], np.abs(p[nz])), 0.0


def depth_errors(pred, gt) -> dict[str, float]:
    """Errors between aligned predictions and ground truth, 1-D arrays of valid pixels,
    computed in the inputs' promoted dtype (float32 inputs stay float32, as in the
    reference's torch code).

    abs_rel = mean(|p − g| / g); sq_rel = mean((p − g)² / g); rmse = sqrt(mean((p − g)²));
    then p is clamped to >= 1e-5 and log_rmse = sqrt(mean((ln p − ln g)²)),
    delta_k = mean(max(p/g, g/p) < 1.25^k) (strict) for k = 1, 2, 3 — the reference order.
    """
    p = _as_depth(pred, "pred", "reference", ndim=1)
    g = _as_depth(gt, "gt", "reference", ndim=1)
    same_shape(p, g, "pred", "gt")
    d = p - g
    out = {
        "abs_rel": float(np.mean(np.abs(d) / g)),
        "sq_rel": float(np.mean(d * d / g)),
        "rmse": float(np.sqrt(np.mean(d * d))),
    }
    p = np.maximum(p, p.dtype.type(1e-5))
    out["log_rmse"] = float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2)))
    ratio = np.maximum(p / g, g / p)
    for k in (1, 2, 3):
        out[f"delta_{k}"] = float(np.mean(ratio < 1.25**k))
    return out


def video_depth_metrics(
    pred_depth,
    gt_depth,
    *,
    alignment: str = "scale",
    preset: str | None = None,
    max_depth: float | None = None,
    post_clip_max: float | None = None,
    mask=None,
    precision: str = "reference",
) -> dict[str, float | int]:
    """Video-depth metrics of one sequence, one alignment for the whole sequence, as CUT3R
    ``eval/video_depth/tools.py::depth_evaluation``.

    Args:
        pred_depth, gt_depth: (T, H, W) (or any equal shapes) depths, prediction already
            resized to the ground-truth resolution. Under ``reference`` precision pass them
            in the dtypes the reference sees (model output float32; Sintel gt float32,
            Bonn / KITTI gt float64).
        alignment: see :func:`fit_alignment` (``scale`` = S, ``scale&shift`` = SS).
        preset: ``sintel`` (valid 0<d<70, aligned prediction clipped at 70), ``bonn``
            (0<d<70), ``kitti`` (d>0), or None to use ``max_depth`` / ``post_clip_max``.
        mask: optional extra bool mask (same shape) of pixels to evaluate.
        precision: ``reference`` (default) — the fit, the aligned prediction s·p + t (in
            p's dtype) and the errors in the reference's dtypes; ``float64`` — all in
            float64 (different numbers on float32 inputs: ~1e-4 relative in AbsRel (S) on
            our synthetic cases, up to 1.7e-2 on the inputs of issue #15).

    Valid pixels: gt finite and inside the preset's range (and ``mask``). The prediction
    must be finite on them (ValueError otherwise: a NaN prediction has no defined error).
    With no valid pixel every metric is 0 and ``valid_pixels`` is 0, as in the reference,
    so that pixel-weighted dataset averages ignore the sequence (scale / shift: see
    :func:`fit_alignment`).

    Returns the errors of :func:`depth_errors` plus ``valid_pixels``, ``scale``, ``shift``.
    """
    pred = _as_depth(pred_depth, "pred_depth", precision)
    gt = _as_depth(gt_depth, "gt_depth", precision)
    same_shape(pred, gt, "pred_depth", "gt_depth")
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)} or None, got {preset!r}")
        max_depth, post_clip_max = PRESETS[preset].max_depth, PRESETS[preset].post_clip_max
    ok = valid_mask(gt, max_depth)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != gt.shape or m.dtype != bool:
            raise ValueError(
                f"mask must be a bool array of shape {gt.shape}, got {m.dtype} {m.shape}"
            )
        ok &= m
    p, g = pred[ok], gt[ok]
    if not np.isfinite(p).all():
        raise ValueError("pred_depth must be finite on valid ground-truth pixels")
    s, t = fit_alignment(p, g, alignment, precision)
    n = len(p)
    if n == 0:
        zero = dict.fromkeys(("abs_rel", "sq_rel", "rmse", "log_rmse", "delta_1", "delta_2",
                              "delta_3"), 0.0)
        return {**zero, "valid_pixels": 0, "scale": s, "shift": t}
    if alignment != "none":
        as_p = p.dtype.type
        p = as_p(s) * p + as_p(t)
    if post_clip_max is not None:
        p = np.minimum(p, p.dtype.type(post_clip_max))
    return {**depth_errors(p, g), "valid_pixels": n, "scale": s, "shift": t}


def weighted_average(per_sequence: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Dataset average as CUT3R: each metric averaged over sequences weighted by their
    ``valid_pixels`` (``np.average(..., weights=valid_pixels)``)."""
    rows = list(per_sequence)
    if not rows:
        raise ValueError("per_sequence must not be empty")
    w = np.array([r["valid_pixels"] for r in rows], dtype=np.float64)
    if w.sum() <= 0:
        raise ValueError("no sequence has a valid pixel")
    keys = [k for k in rows[0] if k not in ("valid_pixels", "scale", "shift")]
    out = {k: float(np.average([r[k] for r in rows], weights=w)) for k in keys}
    out["valid_pixels"] = int(w.sum())
    return out
