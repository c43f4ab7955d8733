//! Clamped uniform B-splines: knot vector, Cox–de Boor basis matrix, fitting
//! and arc-length resampling.
//!
//! For `n + 1` control points and degree `p` the knots are
//! `[0]*(p+1) + [i/(n-p+1) for i in 1..=n-p] + [1]*(p+1)` (paper appendix).
//! The basis matrix `W` (`n_tp × n_cp`) is evaluated once at `n_tp` evenly
//! spaced `t ∈ [0, 1]`; a trajectory is `W · C`.
#![allow(clippy::needless_range_loop)] // index loops read best in this numeric code

/// The clamped uniform knot vector for `n_cp` control points of degree `p`.
pub fn clamped_uniform_knots(n_cp: usize, p: usize) -> Vec<f64> {
    assert!(n_cp > p, "need more control points than the degree");
    let n = n_cp - 1;
    let mut u = vec![0.0; p + 1];
    let inner = n - p;
    for i in 1..=inner {
        u.push(i as f64 / (inner + 1) as f64);
    }
    u.extend(std::iter::repeat_n(1.0, p + 1));
    u
}

/// Cox–de Boor recursion: the value of basis function `i` of degree `p` at
/// `t`. At `t = 1` the last basis function is 1 (the half-open interval of
/// degree 0 would otherwise make every function 0 there).
pub fn basis(knots: &[f64], i: usize, p: usize, t: f64) -> f64 {
    let n_cp = knots.len() - p - 1;
    if t >= knots[knots.len() - 1] {
        return if i == n_cp - 1 { 1.0 } else { 0.0 };
    }
    cox_de_boor(knots, i, p, t)
}

fn cox_de_boor(u: &[f64], i: usize, p: usize, t: f64) -> f64 {
    if p == 0 {
        return if u[i] <= t && t < u[i + 1] { 1.0 } else { 0.0 };
    }
    let mut v = 0.0;
    let d1 = u[i + p] - u[i];
    if d1 > 0.0 {
        v += (t - u[i]) / d1 * cox_de_boor(u, i, p - 1, t);
    }
    let d2 = u[i + p + 1] - u[i + 1];
    if d2 > 0.0 {
        v += (u[i + p + 1] - t) / d2 * cox_de_boor(u, i + 1, p - 1, t);
    }
    v
}

/// The basis matrix `W` (`n_tp × n_cp`, row-major) at `n_tp` evenly spaced
/// parameters in `[0, 1]`.
pub fn basis_matrix(n_tp: usize, n_cp: usize, p: usize) -> Vec<f64> {
    let knots = clamped_uniform_knots(n_cp, p);
    let mut w = vec![0.0; n_tp * n_cp];
    for r in 0..n_tp {
        let t = if n_tp == 1 {
            0.0
        } else {
            r as f64 / (n_tp - 1) as f64
        };
        for c in 0..n_cp {
            w[r * n_cp + c] = basis(&knots, c, p, t);
        }
    }
    w
}

/// Evaluates a spline with control points `cp` at `n_tp` evenly spaced `t`.
pub fn evaluate(cp: &[[f64; 3]], n_tp: usize, p: usize) -> Vec<[f64; 3]> {
    let w = basis_matrix(n_tp, cp.len(), p);
    (0..n_tp)
        .map(|r| {
            let mut out = [0.0; 3];
            for (c, q) in cp.iter().enumerate() {
                let b = w[r * cp.len() + c];
                for k in 0..3 {
                    out[k] += b * q[k];
                }
            }
            out
        })
        .collect()
}

/// Least-squares fit of `n_cp` control points to `points` taken at evenly
/// spaced parameters (use [`resample_uniform`] first for arc-length
/// parameters). Small ridge term for stability. End points are interpolated.
pub fn fit(points: &[[f64; 3]], n_cp: usize, p: usize) -> Vec<[f64; 3]> {
    let m = points.len();
    let w = basis_matrix(m, n_cp, p);
    // normal equations A = WᵀW + λI, b = WᵀP
    let mut a = vec![0.0; n_cp * n_cp];
    let mut b = vec![[0.0; 3]; n_cp];
    for r in 0..m {
        let row = &w[r * n_cp..(r + 1) * n_cp];
        for i in 0..n_cp {
            if row[i] == 0.0 {
                continue;
            }
            for j in 0..n_cp {
                a[i * n_cp + j] += row[i] * row[j];
            }
            for k in 0..3 {
                b[i][k] += row[i] * points[r][k];
            }
        }
    }
    for i in 0..n_cp {
        a[i * n_cp + i] += 1e-9;
    }
    let mut cp = solve_spd(a, b, n_cp);
    // clamped spline: first/last control points are the end points
    cp[0] = points[0];
    cp[n_cp - 1] = points[m - 1];
    cp
}

/// Gaussian elimination with partial pivoting for a small dense system.
fn solve_spd(mut a: Vec<f64>, mut b: Vec<[f64; 3]>, n: usize) -> Vec<[f64; 3]> {
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&x, &y| a[x * n + col].abs().total_cmp(&a[y * n + col].abs()))
            .unwrap_or(col);
        if piv != col {
            for j in 0..n {
                a.swap(col * n + j, piv * n + j);
            }
            b.swap(col, piv);
        }
        let d = a[col * n + col];
        for r in col + 1..n {
            let f = a[r * n + col] / d;
            if f == 0.0 {
                continue;
            }
            for j in col..n {
                a[r * n + j] -= f * a[col * n + j];
            }
            for k in 0..3 {
                b[r][k] -= f * b[col][k];
            }
        }
    }
    let mut x = vec![[0.0; 3]; n];
    for r in (0..n).rev() {
        for k in 0..3 {
            let mut s = b[r][k];
            for j in r + 1..n {
                s -= a[r * n + j] * x[j][k];
            }
            x[r][k] = s / a[r * n + r];
        }
    }
    x
}

/// Path length of a polyline.
pub fn path_length<const D: usize>(pts: &[[f64; D]]) -> f64 {
    pts.windows(2).map(|w| dist(&w[0], &w[1])).sum()
}

fn dist<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    (0..D).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Resamples a polyline to `n` points evenly spaced in arc length (the
/// "densely fitted and resampled to uniform spacing" ground truth). A
/// polyline of zero length gives `n` copies of its first point.
pub fn resample_uniform<const D: usize>(pts: &[[f64; D]], n: usize) -> Vec<[f64; D]> {
    let mut cum = vec![0.0];
    for w in pts.windows(2) {
        let l = cum[cum.len() - 1] + dist(&w[0], &w[1]);
        cum.push(l);
    }
    let total = cum[cum.len() - 1];
    if total <= 0.0 || pts.len() < 2 {
        return vec![pts[0]; n];
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    for i in 0..n {
        let s = total * i as f64 / (n - 1).max(1) as f64;
        while seg + 2 < cum.len() && cum[seg + 1] < s {
            seg += 1;
        }
        let l = cum[seg + 1] - cum[seg];
        let a = if l > 0.0 {
            ((s - cum[seg]) / l).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut q = [0.0; D];
        for k in 0..D {
            q[k] = pts[seg][k] + a * (pts[seg + 1][k] - pts[seg][k]);
        }
        out.push(q);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knots_match_the_paper_formula() {
        let u = clamped_uniform_knots(6, 3);
        let want = [0.0, 0.0, 0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.0, 1.0, 1.0];
        assert_eq!(u.len(), want.len());
        for (a, b) in u.iter().zip(want) {
            assert!((a - b).abs() < 1e-12);
        }
        assert_eq!(clamped_uniform_knots(20, 3).len(), 24);
    }

    #[test]
    fn partition_of_unity_and_nonnegativity() {
        let w = basis_matrix(100, 20, 3);
        for r in 0..100 {
            let row = &w[r * 20..(r + 1) * 20];
            let s: f64 = row.iter().sum();
            assert!((s - 1.0).abs() < 1e-12, "row {r} sums to {s}");
            assert!(row.iter().all(|&b| b >= 0.0));
            // local support: at most p+1 = 4 non-zero entries
            assert!(row.iter().filter(|&&b| b > 0.0).count() <= 4);
        }
    }

    #[test]
    fn endpoints_are_interpolated() {
        let w = basis_matrix(100, 20, 3);
        assert_eq!(w[0], 1.0);
        assert!(w[1..20].iter().all(|&b| b == 0.0));
        assert_eq!(w[99 * 20 + 19], 1.0);
        assert!(w[99 * 20..99 * 20 + 19].iter().all(|&b| b == 0.0));
    }

    #[test]
    fn known_values_single_segment_is_bernstein() {
        // 4 control points, degree 3: knots [0,0,0,0,1,1,1,1] → Bernstein basis
        let u = clamped_uniform_knots(4, 3);
        let t: f64 = 0.3;
        let want = [
            (1.0 - t).powi(3),
            3.0 * t * (1.0 - t).powi(2),
            3.0 * t * t * (1.0 - t),
            t.powi(3),
        ];
        for (i, w) in want.iter().enumerate() {
            assert!((basis(&u, i, 3, t) - w).abs() < 1e-12);
        }
    }

    #[test]
    fn known_values_uniform_interior() {
        // 5 control points, degree 3: knots [0,0,0,0,0.5,1,1,1,1]. At t = 0.5
        // the basis is (0, 1/4, 1/2, 1/4, 0) (hand-computed via Cox–de Boor).
        let u = clamped_uniform_knots(5, 3);
        let v: Vec<f64> = (0..5).map(|i| basis(&u, i, 3, 0.5)).collect();
        let want = [0.0, 0.25, 0.5, 0.25, 0.0];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{v:?}");
        }
    }

    #[test]
    fn fit_recovers_a_spline() {
        let cp: Vec<[f64; 3]> = (0..20)
            .map(|i| {
                let s = i as f64 / 19.0;
                [s, (3.0 * s).sin(), s * s]
            })
            .collect();
        let pts = evaluate(&cp, 200, 3);
        let fitted = fit(&pts, 20, 3);
        let again = evaluate(&fitted, 200, 3);
        for (a, b) in pts.iter().zip(&again) {
            assert!(dist(a, b) < 1e-6);
        }
    }

    #[test]
    fn resample_is_uniform_in_arc_length() {
        let pts = [[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]];
        let r = resample_uniform(&pts, 5);
        assert_eq!(r[0], [0.0, 0.0]);
        assert_eq!(r[4], [1.0, 3.0]);
        assert!((r[1][0] - 1.0).abs() < 1e-12 && r[1][1].abs() < 1e-12);
        assert!((r[2][1] - 1.0).abs() < 1e-12);
        assert!((path_length(&r) - 4.0).abs() < 1e-12);
    }
}
