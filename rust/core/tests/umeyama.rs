mod common;

use common::{assert_sim3_close, flat, Rng};
use d4rt_geometry::sim3::Sim3;
use d4rt_geometry::umeyama::{umeyama, umeyama_robust, Huber};
use d4rt_geometry::GeomError;
use nalgebra::{Matrix3, Vector3};

const NONE: Option<&[f64]> = None;

/// `b` random problems of `n` points: (src, dst, truths).
fn problems(rng: &mut Rng, b: usize, n: usize) -> (Vec<f64>, Vec<f64>, Vec<Sim3>) {
    let (mut src, mut dst, mut truth) = (vec![], vec![], vec![]);
    for _ in 0..b {
        let f = rng.sim3();
        let centre = rng.vec3(20.0);
        let pts: Vec<Vector3<f64>> = (0..n).map(|_| centre + rng.vec3(3.0)).collect();
        src.extend(flat(&pts));
        dst.extend(flat(&pts.iter().map(|p| f.apply(p)).collect::<Vec<_>>()));
        truth.push(f);
    }
    (src, dst, truth)
}

#[test]
fn recovers_random_sim3_f64() {
    let mut rng = Rng::new(1);
    for n in [3, 4, 16, 100] {
        let (src, dst, truth) = problems(&mut rng, 50, n);
        let fits = umeyama(&src, &dst, NONE, 50, n, true).unwrap();
        for (fit, want) in fits.iter().zip(&truth) {
            assert!(fit.ok);
            assert_sim3_close(&fit.sim3, want, 1e-9);
            assert!(fit.rms < 1e-9);
            assert!((fit.sim3.rotation.determinant() - 1.0).abs() < 1e-12);
        }
    }
}

#[test]
fn recovers_random_sim3_f32() {
    let mut rng = Rng::new(2);
    let (src, dst, truth) = problems(&mut rng, 100, 32);
    let (s32, d32): (Vec<f32>, Vec<f32>) = (
        src.iter().map(|&x| x as f32).collect(),
        dst.iter().map(|&x| x as f32).collect(),
    );
    let fits = umeyama(&s32, &d32, None::<&[f32]>, 100, 32, true).unwrap();
    for (fit, want) in fits.iter().zip(&truth) {
        assert!(fit.ok);
        assert_sim3_close(&fit.sim3, want, 1e-4);
    }
}

#[test]
fn weights_select_the_inliers() {
    let mut rng = Rng::new(3);
    let n = 40;
    let (src, mut dst, truth) = problems(&mut rng, 1, n);
    let mut w = vec![1.0; n];
    for i in 0..10 {
        dst[3 * i] += 50.0; // outliers with zero weight
        w[i] = 0.0;
    }
    for (i, wi) in w.iter_mut().enumerate().skip(10) {
        *wi = 0.5 + i as f64; // uneven positive weights: noise-free inliers still exact
    }
    let fit = umeyama(&src, &dst, Some(&w), 1, n, true).unwrap()[0];
    assert!(fit.ok);
    assert_sim3_close(&fit.sim3, &truth[0], 1e-9);
}

#[test]
fn se3_mode_keeps_unit_scale() {
    let mut rng = Rng::new(4);
    let (src, _, _) = problems(&mut rng, 1, 20);
    let mut f = rng.sim3();
    f.scale = 1.0;
    let pts: Vec<Vector3<f64>> = src
        .chunks(3)
        .map(|p| f.apply(&Vector3::new(p[0], p[1], p[2])))
        .collect();
    let fit = umeyama(&src, &flat(&pts), NONE, 1, 20, false).unwrap()[0];
    assert!(fit.ok);
    assert_eq!(fit.sim3.scale, 1.0);
    assert_sim3_close(&fit.sim3, &f, 1e-9);
}

#[test]
fn reflection_gives_a_proper_rotation() {
    let mut rng = Rng::new(5);
    let n = 30;
    let pts: Vec<Vector3<f64>> = (0..n).map(|_| rng.vec3(2.0)).collect();
    let mirrored: Vec<Vector3<f64>> = pts.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
    let fit = umeyama(&flat(&pts), &flat(&mirrored), NONE, 1, n, true).unwrap()[0];
    assert!(fit.ok);
    assert!((fit.sim3.rotation.determinant() - 1.0).abs() < 1e-12);
    let rtr = fit.sim3.rotation.transpose() * fit.sim3.rotation;
    assert!((rtr - Matrix3::identity()).abs().max() < 1e-12);
    assert!(
        fit.rms > 0.1,
        "a mirror image cannot be matched by a rotation"
    );
}

#[test]
fn planar_points_are_solved_exactly() {
    let mut rng = Rng::new(6);
    let f = rng.sim3();
    let pts: Vec<Vector3<f64>> = (0..25)
        .map(|_| Vector3::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 0.0))
        .collect();
    let out: Vec<Vector3<f64>> = pts.iter().map(|p| f.apply(p)).collect();
    let fit = umeyama(&flat(&pts), &flat(&out), NONE, 1, 25, true).unwrap()[0];
    assert!(fit.ok);
    assert_sim3_close(&fit.sim3, &f, 1e-9);
}

#[test]
fn degenerate_problems_are_flagged_with_finite_identity() {
    let mut rng = Rng::new(7);
    let f = rng.sim3();
    let d = rng.vec3(1.0);
    let collinear: Vec<Vector3<f64>> = (0..10)
        .map(|i| Vector3::new(1.0, 2.0, 3.0) + d * i as f64)
        .collect();
    let coincident: Vec<Vector3<f64>> = vec![Vector3::new(1.0, 2.0, 3.0); 10];
    let spread: Vec<Vector3<f64>> = (0..10).map(|_| rng.vec3(1.0)).collect();
    let two: Vec<Vector3<f64>> = spread[..2].to_vec();
    type Case = (Vec<Vector3<f64>>, Vec<Vector3<f64>>, Option<Vec<f64>>);
    let cases: Vec<Case> = vec![
        (
            collinear.clone(),
            collinear.iter().map(|p| f.apply(p)).collect(),
            None,
        ),
        (
            coincident.clone(),
            coincident.iter().map(|p| f.apply(p)).collect(),
            None,
        ),
        (spread.clone(), coincident.clone(), None),
        (
            spread.clone(),
            spread.iter().map(|p| f.apply(p)).collect(),
            Some(vec![0.0; 10]),
        ),
        (two.clone(), two.iter().map(|p| f.apply(p)).collect(), None),
    ];
    for (i, (s, t, w)) in cases.iter().enumerate() {
        let fit = umeyama(&flat(s), &flat(t), w.as_deref(), 1, s.len(), true).unwrap()[0];
        assert!(!fit.ok, "case {i} must be degenerate");
        assert_eq!(fit.sim3, Sim3::identity(), "case {i}");
        assert!(fit.rms.is_finite(), "case {i}");
    }
}

#[test]
fn collinear_f32_is_flagged() {
    let pts: Vec<f32> = (0..20)
        .flat_map(|i| {
            [
                100.0 + 0.3 * i as f32,
                -50.0 + 0.7 * i as f32,
                7.0 - 0.1 * i as f32,
            ]
        })
        .collect();
    let dst: Vec<f32> = pts.iter().map(|x| 2.0 * x + 1.0).collect();
    let fit = umeyama(&pts, &dst, None::<&[f32]>, 1, 20, true).unwrap()[0];
    assert!(!fit.ok);
}

#[test]
fn bad_inputs_are_errors() {
    let src = vec![0.0f64; 12];
    let err = |r: Result<_, GeomError>| r.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err(umeyama(&src, &src[..9], NONE, 1, 4, true)).starts_with("dst"));
    assert!(err(umeyama(&src, &src, Some(&[1.0; 3][..]), 1, 4, true)).starts_with("weights"));
    assert!(err(umeyama(&src, &src, NONE, 0, 4, true)).starts_with("src"));
    let mut bad = src.clone();
    bad[5] = f64::NAN;
    assert!(err(umeyama(&bad, &src, NONE, 1, 4, true)).starts_with("src"));
    assert!(err(umeyama(&src, &bad, NONE, 1, 4, true)).starts_with("dst"));
    bad[5] = f64::INFINITY;
    assert!(err(umeyama(&src, &bad, NONE, 1, 4, true)).starts_with("dst"));
    assert!(err(umeyama(
        &src,
        &src,
        Some(&[1.0, -1.0, 1.0, 1.0][..]),
        1,
        4,
        true
    ))
    .starts_with("weights"));
    assert!(err(umeyama(
        &src,
        &src,
        Some(&[1.0, f64::NAN, 1.0, 1.0][..]),
        1,
        4,
        true
    ))
    .starts_with("weights"));
    assert!(err(umeyama_robust(
        &src,
        &src,
        NONE,
        1,
        4,
        true,
        Huber {
            delta: Some(0.0),
            max_iters: 5
        }
    ))
    .starts_with("delta"));
}

#[test]
fn large_problems_match_regardless_of_threads() {
    let mut rng = Rng::new(8);
    let n = 100_000;
    let (src, mut dst, truth) = problems(&mut rng, 1, n);
    for x in dst.iter_mut() {
        *x += 1e-3 * rng.normal();
    }
    d4rt_geometry::pool::set_num_threads(1).unwrap();
    let one = umeyama(&src, &dst, NONE, 1, n, true).unwrap()[0];
    d4rt_geometry::pool::set_num_threads(2).unwrap();
    let two = umeyama(&src, &dst, NONE, 1, n, true).unwrap()[0];
    assert_eq!(one, two, "chunked sums are added in a fixed order");
    assert_sim3_close(&one.sim3, &truth[0], 1e-3);
    assert!((one.rms - 1e-3 * 3f64.sqrt()).abs() < 1e-4);
}

#[test]
fn robust_fit_ignores_outliers() {
    let mut rng = Rng::new(9);
    let n = 200;
    let (src, mut dst, truth) = problems(&mut rng, 1, n);
    for x in dst.iter_mut() {
        *x += 1e-3 * rng.normal();
    }
    for i in 0..40 {
        for c in 0..3 {
            dst[3 * i + c] += rng.uniform(-30.0, 30.0);
        }
    }
    let plain = umeyama(&src, &dst, NONE, 1, n, true).unwrap()[0];
    let robust = umeyama_robust(
        &src,
        &dst,
        NONE,
        1,
        n,
        true,
        Huber {
            delta: None,
            max_iters: 50,
        },
    )
    .unwrap()[0];
    let fixed = umeyama_robust(
        &src,
        &dst,
        NONE,
        1,
        n,
        true,
        Huber {
            delta: Some(0.01),
            max_iters: 50,
        },
    )
    .unwrap()[0];
    let rot_err = |f: &Sim3| (f.rotation - truth[0].rotation).abs().max();
    assert!(robust.ok && fixed.ok);
    assert!(
        rot_err(&plain.sim3) > 1e-2,
        "outliers must hurt the plain fit"
    );
    assert!(rot_err(&robust.sim3) < 2e-3, "{}", rot_err(&robust.sim3));
    assert!(rot_err(&fixed.sim3) < 2e-3, "{}", rot_err(&fixed.sim3));
    // Without outliers and noise, the robust fit is the plain one.
    let (s2, d2, t2) = problems(&mut rng, 3, 10);
    for (f, want) in umeyama_robust(
        &s2,
        &d2,
        NONE,
        3,
        10,
        true,
        Huber {
            delta: None,
            max_iters: 10,
        },
    )
    .unwrap()
    .iter()
    .zip(&t2)
    {
        assert_sim3_close(&f.sim3, want, 1e-9);
    }
}

/// Angle (rad) of `a·bᵀ`, accurate near 0: `|a − b|_F = 2√2 sin(angle / 2)`.
fn rotation_angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    2.0 * ((a - b).norm() / 8f64.sqrt()).min(1.0).asin()
}

#[test]
fn exact_at_extreme_magnitudes() {
    let mut rng = Rng::new(10);
    let huber = Huber {
        delta: None,
        max_iters: 20,
    };
    for magnitude in [1e-150, 1e-50, 1.0, 1e20, 1e35, 1e60, 1e150] {
        let mut f = rng.sim3();
        f.scale = 2.0;
        f.translation *= magnitude;
        let pts: Vec<Vector3<f64>> = (0..20).map(|_| rng.vec3(magnitude)).collect();
        let (src, dst) = (
            flat(&pts),
            flat(&pts.iter().map(|p| f.apply(p)).collect::<Vec<_>>()),
        );
        let plain = umeyama(&src, &dst, NONE, 1, 20, true).unwrap()[0];
        let robust = umeyama_robust(&src, &dst, NONE, 1, 20, true, huber).unwrap()[0];
        for fit in [plain, robust] {
            assert!(fit.ok, "{magnitude:e}");
            assert!(
                (fit.sim3.scale / 2.0 - 1.0).abs() <= 1e-12,
                "{magnitude:e}: {fit:?}"
            );
            assert!(
                rotation_angle(&fit.sim3.rotation, &f.rotation) <= 1e-12,
                "{magnitude:e}"
            );
            let terr = (fit.sim3.translation - f.translation).abs().max();
            assert!(terr <= 1e-12 * magnitude, "{magnitude:e}: {terr:e}");
            assert!(fit.rms <= 1e-12 * magnitude, "{magnitude:e}: {fit:?}");
        }
    }
}

#[test]
fn f32_exact_at_extreme_magnitudes() {
    let mut rng = Rng::new(11);
    for magnitude in [1e-30, 1e30] {
        let mut f = rng.sim3();
        f.translation *= magnitude;
        let pts: Vec<Vector3<f64>> = (0..20).map(|_| rng.vec3(magnitude)).collect();
        let to32 = |p: &[Vector3<f64>]| flat(p).iter().map(|&x| x as f32).collect::<Vec<_>>();
        let (src, dst) = (
            to32(&pts),
            to32(&pts.iter().map(|p| f.apply(p)).collect::<Vec<_>>()),
        );
        let fit = umeyama(&src, &dst, None::<&[f32]>, 1, 20, true).unwrap()[0];
        assert!(fit.ok, "{magnitude:e}");
        assert!(
            (fit.sim3.scale / f.scale - 1.0).abs() <= 1e-5,
            "{magnitude:e}"
        );
        assert!(
            rotation_angle(&fit.sim3.rotation, &f.rotation) <= 1e-5,
            "{magnitude:e}"
        );
        let terr = (fit.sim3.translation - f.translation).abs().max();
        assert!(terr <= 1e-5 * magnitude, "{magnitude:e}: {terr:e}");
    }
}
