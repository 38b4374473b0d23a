//! pyo3 bindings: the compiled module `d4rt._core`.
//!
//! Thin layer over `d4rt-geometry`: arrays must be C-contiguous numpy arrays (the Python
//! face `d4rt.geometry` converts and checks shapes first); float arguments share the dtype
//! of the first one (float32 or float64). Every computation runs with the GIL released
//! inside `catch_unwind`; core errors become `ValueError`, dtype errors `TypeError`.

use d4rt_geometry::grid::OccupancyGrid as Grid;
use d4rt_geometry::sim3::Sim3;
use d4rt_geometry::umeyama::Fit;
use d4rt_geometry::{focal, pool, sim3, umeyama, GeomError, Real};
use numpy::{
    Element, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Borrow `obj` as a C-contiguous array of `T`, or a TypeError/ValueError naming `arg`.
fn arr<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    arg: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let a: PyReadonlyArrayDyn<'py, T> = obj.extract().map_err(|_| {
        let want = numpy::dtype::<T>(obj.py());
        PyTypeError::new_err(format!("{arg}: expected a numpy array of dtype {want}"))
    })?;
    if !a.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{arg}: array must be C-contiguous"
        )));
    }
    Ok(a)
}

fn opt_arr<'py, T: Element>(
    obj: Option<&Bound<'py, PyAny>>,
    arg: &str,
) -> PyResult<Option<PyReadonlyArrayDyn<'py, T>>> {
    obj.map(|o| arr(o, arg)).transpose()
}

fn is_f32(obj: &Bound<'_, PyAny>) -> bool {
    obj.cast::<PyArrayDyn<f32>>().is_ok()
}

/// Call `$f::<f32>` or `$f::<f64>` by the dtype of `$first`.
macro_rules! by_dtype {
    ($first:expr, $f:ident($($a:expr),*)) => {
        if is_f32($first) { $f::<f32>($($a),*) } else { $f::<f64>($($a),*) }
    };
}

/// Run `f` without the GIL; core errors become ValueError, panics RuntimeError.
fn run<R: Send>(py: Python<'_>, f: impl FnOnce() -> Result<R, GeomError> + Send) -> PyResult<R> {
    py.detach(|| catch_unwind(AssertUnwindSafe(f)))
        .map_err(|_| {
            PyRuntimeError::new_err("internal error in d4rt._core (a bug: please report)")
        })?
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

fn as_slice<'a, T: Element>(a: &'a PyReadonlyArrayDyn<'_, T>) -> &'a [T] {
    a.as_slice().unwrap_or(&[]) // contiguity was checked by `arr`
}

type Sim3Arrays<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>);
type FitArrays<'py> = (
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

/// (scale (K,), R (K,3,3), t (K,3)) as float64 arrays.
fn sim3s_to_py<'py>(py: Python<'py>, sims: &[Sim3]) -> PyResult<Sim3Arrays<'py>> {
    let k = sims.len();
    // nalgebra stores column-major: the transpose's storage is the row-major rotation.
    let rot: Vec<f64> = sims
        .iter()
        .flat_map(|f| f.rotation.transpose().data.0.into_iter().flatten())
        .collect();
    let tr: Vec<f64> = sims.iter().flat_map(|f| f.translation.data.0[0]).collect();
    Ok((
        PyArray1::from_vec(py, sims.iter().map(|f| f.scale).collect()).into_any(),
        PyArray1::from_vec(py, rot).reshape([k, 3, 3])?.into_any(),
        PyArray1::from_vec(py, tr).reshape([k, 3])?.into_any(),
    ))
}

/// (scale, R, t, ok (B,) bool, rms (B,)).
fn fits_to_py(py: Python<'_>, fits: Vec<Fit>) -> PyResult<FitArrays<'_>> {
    let sims: Vec<Sim3> = fits.iter().map(|f| f.sim3).collect();
    let (s, r, t) = sim3s_to_py(py, &sims)?;
    let ok = PyArray1::from_vec(py, fits.iter().map(|f| f.ok).collect()).into_any();
    let rms = PyArray1::from_vec(py, fits.iter().map(|f| f.rms).collect()).into_any();
    Ok((s, r, t, ok, rms))
}

fn fit_impl<'py, T: Real + Element>(
    src: &Bound<'py, PyAny>,
    dst: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    b: usize,
    n: usize,
    with_scale: bool,
    robust: Option<(Option<f64>, usize)>,
) -> PyResult<FitArrays<'py>> {
    let py = src.py();
    let (s, d) = (arr::<T>(src, "src")?, arr::<T>(dst, "dst")?);
    let w = opt_arr::<T>(weights, "weights")?;
    let (s, d, w) = (as_slice(&s), as_slice(&d), w.as_ref().map(as_slice));
    let fits = run(py, || match robust {
        None => umeyama::umeyama(s, d, w, b, n, with_scale),
        Some((delta, max_iters)) => umeyama::umeyama_robust(
            s,
            d,
            w,
            b,
            n,
            with_scale,
            umeyama::Huber { delta, max_iters },
        ),
    })?;
    fits_to_py(py, fits)
}

/// Batched Umeyama on C-ordered (B,N,3) arrays: (scale, R, t, ok, rms) as float64.
#[pyfunction]
#[pyo3(signature = (src, dst, weights, b, n, with_scale))]
fn umeyama_fit<'py>(
    src: &Bound<'py, PyAny>,
    dst: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    b: usize,
    n: usize,
    with_scale: bool,
) -> PyResult<FitArrays<'py>> {
    by_dtype!(src, fit_impl(src, dst, weights, b, n, with_scale, None))
}

/// Huber-IRLS Umeyama (delta None = adaptive); same outputs as `umeyama_fit`.
#[pyfunction]
#[pyo3(signature = (src, dst, weights, b, n, with_scale, delta, max_iters))]
#[allow(clippy::too_many_arguments)]
fn umeyama_robust_fit<'py>(
    src: &Bound<'py, PyAny>,
    dst: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    b: usize,
    n: usize,
    with_scale: bool,
    delta: Option<f64>,
    max_iters: usize,
) -> PyResult<FitArrays<'py>> {
    by_dtype!(
        src,
        fit_impl(
            src,
            dst,
            weights,
            b,
            n,
            with_scale,
            Some((delta, max_iters))
        )
    )
}

type FocalArrays<'py> = (
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

fn focal_impl<'py, T: Real + Element>(
    points: &Bound<'py, PyAny>,
    uv: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
    b: usize,
    n: usize,
    min_abs: f64,
) -> PyResult<FocalArrays<'py>> {
    let py = points.py();
    let (p, q) = (arr::<T>(points, "points")?, arr::<T>(uv, "uv")?);
    let m = opt_arr::<bool>(mask, "mask")?;
    let (p, q, m) = (as_slice(&p), as_slice(&q), m.as_ref().map(as_slice));
    let fits = run(py, || focal::estimate_focal(p, q, m, b, n, min_abs))?;
    let col = |f: fn(&focal::FocalFit) -> f64| {
        PyArray1::from_vec(py, fits.iter().map(f).collect()).into_any()
    };
    let count = |f: fn(&focal::FocalFit) -> usize| {
        PyArray1::from_vec(py, fits.iter().map(|x| f(x) as i64).collect()).into_any()
    };
    Ok((
        col(|f| f.fx),
        col(|f| f.fy),
        count(|f| f.count_x),
        count(|f| f.count_y),
        PyArray1::from_vec(py, fits.iter().map(|f| f.ok).collect()).into_any(),
    ))
}

/// Median focal per batch element: (fx, fy, count_x int64, count_y int64, ok bool).
#[pyfunction]
#[pyo3(signature = (points, uv, mask, b, n, min_abs))]
fn estimate_focal<'py>(
    points: &Bound<'py, PyAny>,
    uv: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
    b: usize,
    n: usize,
    min_abs: f64,
) -> PyResult<FocalArrays<'py>> {
    by_dtype!(points, focal_impl(points, uv, mask, b, n, min_abs))
}

fn align_impl<'py, T: Real + Element>(
    points_a: &Bound<'py, PyAny>,
    points_b: &Bound<'py, PyAny>,
    conf_a: &Bound<'py, PyAny>,
    conf_b: &Bound<'py, PyAny>,
    keep_ratio: f64,
    with_scale: bool,
) -> PyResult<FitArrays<'py>> {
    let py = points_a.py();
    let (pa, pb) = (
        arr::<T>(points_a, "points_a")?,
        arr::<T>(points_b, "points_b")?,
    );
    let (ca, cb) = (arr::<T>(conf_a, "conf_a")?, arr::<T>(conf_b, "conf_b")?);
    let (pa, pb, ca, cb) = (as_slice(&pa), as_slice(&pb), as_slice(&ca), as_slice(&cb));
    let fit = run(py, || {
        sim3::align_chunks(pa, pb, ca, cb, keep_ratio, with_scale)
    })?;
    fits_to_py(py, vec![fit])
}

/// Sim(3) mapping chunk b into chunk a from the top `keep_ratio` points (batch of one).
#[pyfunction]
#[pyo3(signature = (points_a, points_b, conf_a, conf_b, keep_ratio, with_scale))]
fn align_chunks<'py>(
    points_a: &Bound<'py, PyAny>,
    points_b: &Bound<'py, PyAny>,
    conf_a: &Bound<'py, PyAny>,
    conf_b: &Bound<'py, PyAny>,
    keep_ratio: f64,
    with_scale: bool,
) -> PyResult<FitArrays<'py>> {
    by_dtype!(
        points_a,
        align_impl(points_a, points_b, conf_a, conf_b, keep_ratio, with_scale)
    )
}

fn chain_impl<'py, T: Real + Element>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
) -> PyResult<Sim3Arrays<'py>> {
    let py = scale.py();
    let (s, r, t) = (
        arr::<T>(scale, "scale")?,
        arr::<T>(rotation, "R")?,
        arr::<T>(translation, "t")?,
    );
    let (s, r, t) = (as_slice(&s), as_slice(&r), as_slice(&t));
    let sims = run(py, || sim3::chain(s, r, t))?;
    sim3s_to_py(py, &sims)
}

/// Chain K pairwise transforms (k+1 → k) into K+1 transforms into chunk 0 (float64).
#[pyfunction]
fn chain_sim3<'py>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
) -> PyResult<Sim3Arrays<'py>> {
    by_dtype!(scale, chain_impl(scale, rotation, translation))
}

fn apply_impl<'py, T: Real + Element>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
    data: &Bound<'py, PyAny>,
    poses: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let py = scale.py();
    let (s, r, t) = (
        arr::<T>(scale, "scale")?,
        arr::<T>(rotation, "R")?,
        arr::<T>(translation, "t")?,
    );
    let x = arr::<T>(data, if poses { "cam_to_world" } else { "points" })?;
    let (s, r, t, xs) = (as_slice(&s), as_slice(&r), as_slice(&t), as_slice(&x));
    let out = run(py, || {
        if poses {
            sim3::apply_poses(s, r, t, xs)
        } else {
            sim3::apply_points(s, r, t, xs)
        }
    })?;
    Ok(PyArray1::from_vec(py, out)
        .reshape(x.shape().to_vec())?
        .into_any())
}

/// K transforms applied to K equal groups of points (..., 3); same dtype and shape.
#[pyfunction]
fn apply_sim3<'py>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
    points: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(
        scale,
        apply_impl(scale, rotation, translation, points, false)
    )
}

/// K transforms applied to K equal groups of cam_to_world (..., 4, 4).
#[pyfunction]
fn apply_sim3_to_poses<'py>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
    cam_to_world: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(
        scale,
        apply_impl(scale, rotation, translation, cam_to_world, true)
    )
}

fn matrix_impl<'py, T: Real + Element>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let py = scale.py();
    let (s, r, t) = (
        arr::<T>(scale, "scale")?,
        arr::<T>(rotation, "R")?,
        arr::<T>(translation, "t")?,
    );
    let (s, r, t) = (as_slice(&s), as_slice(&r), as_slice(&t));
    let out = run(py, || sim3::to_matrices(s, r, t))?;
    Ok(PyArray1::from_vec(py, out)
        .reshape([s.len(), 4, 4])?
        .into_any())
}

/// K transforms (scale (K,), R (K,3,3), t (K,3)) as (K, 4, 4) matrices `[[s R, t], [0, 1]]`.
#[pyfunction]
fn sim3_to_matrix<'py>(
    scale: &Bound<'py, PyAny>,
    rotation: &Bound<'py, PyAny>,
    translation: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    by_dtype!(scale, matrix_impl(scale, rotation, translation))
}

/// Use `1 <= n <= max_threads()` threads in the Rust core (else ValueError, pool unchanged).
#[pyfunction]
fn set_num_threads(py: Python<'_>, n: usize) -> PyResult<()> {
    py.detach(|| pool::set_num_threads(n))
        .map_err(PyValueError::new_err)
}

/// The largest thread count any setter accepts: 4 × the CPUs this process may use.
#[pyfunction]
fn max_threads() -> usize {
    pool::max_threads()
}

/// Threads of the Rust core.
#[pyfunction]
fn get_num_threads(py: Python<'_>) -> usize {
    py.detach(pool::num_threads)
}

/// Occupancy grid of dense tracking: one visited bit per pixel of a (T, H, W) video.
#[pyclass(module = "d4rt._core")]
struct OccupancyGrid {
    inner: Grid,
}

#[pymethods]
impl OccupancyGrid {
    #[new]
    #[pyo3(signature = (t, h, w))]
    fn new(t: usize, h: usize, w: usize) -> PyResult<Self> {
        Grid::new(t, h, w)
            .map(|inner| OccupancyGrid { inner })
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    #[getter(T)]
    fn t(&self) -> usize {
        self.inner.shape().0
    }
    #[getter(H)]
    fn h(&self) -> usize {
        self.inner.shape().1
    }
    #[getter(W)]
    fn w(&self) -> usize {
        self.inner.shape().2
    }

    fn remaining(&self) -> u64 {
        self.inner.remaining()
    }

    fn remaining_per_frame<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        PyArray1::from_vec(
            py,
            self.inner
                .remaining_per_frame()
                .iter()
                .map(|&r| r as i64)
                .collect(),
        )
    }

    fn coverage(&self) -> f64 {
        self.inner.coverage()
    }

    /// Visited flags, (T, H, W) bool.
    fn visited<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (t, h, w) = self.inner.shape();
        let g = &self.inner;
        let v = run(py, || Ok(g.visited()))?;
        Ok(PyArray1::from_vec(py, v).reshape([t, h, w])?.into_any())
    }

    /// Up to `n` unvisited pixels as (n', 3) int64 rows (t, y, x), deterministic for `seed`.
    fn sample_unvisited<'py>(
        &self,
        py: Python<'py>,
        n: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let g = &self.inner;
        let rows = run(py, || Ok(g.sample_unvisited(n, seed)))?;
        let k = rows.len();
        Ok(PyArray1::from_vec(py, rows.concat())
            .reshape([k, 3])?
            .into_any())
    }

    /// Up to `n` unvisited pixels of the earliest frame that has any, as (n', 3) int64 rows.
    fn sample_earliest<'py>(&self, py: Python<'py>, n: usize) -> PyResult<Bound<'py, PyAny>> {
        let g = &self.inner;
        let rows = run(py, || Ok(g.sample_earliest(n)))?;
        let k = rows.len();
        Ok(PyArray1::from_vec(py, rows.concat())
            .reshape([k, 3])?
            .into_any())
    }

    /// Mark (n, 3) int64 rows (t, y, x); returns how many pixels were newly visited.
    fn mark(&mut self, py: Python<'_>, tyx: &Bound<'_, PyAny>) -> PyResult<u64> {
        let a = arr::<i64>(tyx, "tyx")?;
        let (s, g) = (as_slice(&a), &mut self.inner);
        run(py, || g.mark(s))
    }

    /// Mark the pixel of every visible track point: `tracks_uv` (B, T, 2), `visible` (B, T).
    fn mark_visible(
        &mut self,
        py: Python<'_>,
        tracks_uv: &Bound<'_, PyAny>,
        visible: &Bound<'_, PyAny>,
        b: usize,
    ) -> PyResult<u64> {
        let vis = arr::<bool>(visible, "visible")?;
        let g = &mut self.inner;
        if is_f32(tracks_uv) {
            let uv = arr::<f32>(tracks_uv, "tracks_uv")?;
            let (u, v) = (as_slice(&uv), as_slice(&vis));
            run(py, || g.mark_visible(u, v, b))
        } else {
            let uv = arr::<f64>(tracks_uv, "tracks_uv")?;
            let (u, v) = (as_slice(&uv), as_slice(&vis));
            run(py, || g.mark_visible(u, v, b))
        }
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(umeyama_fit, m)?)?;
    m.add_function(wrap_pyfunction!(umeyama_robust_fit, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_focal, m)?)?;
    m.add_function(wrap_pyfunction!(align_chunks, m)?)?;
    m.add_function(wrap_pyfunction!(chain_sim3, m)?)?;
    m.add_function(wrap_pyfunction!(apply_sim3, m)?)?;
    m.add_function(wrap_pyfunction!(apply_sim3_to_poses, m)?)?;
    m.add_function(wrap_pyfunction!(sim3_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(max_threads, m)?)?;
    m.add_class::<OccupancyGrid>()?;
    Ok(())
}
