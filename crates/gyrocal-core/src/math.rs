//! Floating-point functions that work without `std` (through `libm`), and small helpers.
//!
//! `f64::sqrt` and friends live in `std`; the core is `no_std`, so it calls these instead.

/// Square root. With `std`, the standard library's, which the compiler knows and can
/// vectorise (`libm`'s is the same correctly rounded instruction, behind inline assembly that
/// it cannot).
#[inline]
pub fn sqrt(x: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        x.sqrt()
    }
    #[cfg(not(feature = "std"))]
    {
        libm::sqrt(x)
    }
}
/// Cube root (real, odd: `cbrt(-8) = -2`).
#[inline]
pub fn cbrt(x: f64) -> f64 {
    libm::cbrt(x)
}
/// Sine.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}
/// Cosine.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}
/// Arc sine.
#[inline]
pub fn asin(x: f64) -> f64 {
    libm::asin(x)
}
/// Arc cosine.
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}
/// Four-quadrant arc tangent of `y / x`.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}
/// Absolute value.
#[inline]
pub fn abs(x: f64) -> f64 {
    libm::fabs(x)
}
/// `x` squared.
#[inline]
pub fn sq(x: f64) -> f64 {
    x * x
}
/// Euclidean norm of `(x, y)` without undue overflow.
#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

/// `Phi(hi) - Phi(lo)`, the probability of `[lo, hi]` under the standard normal distribution
/// (either end may be infinite), with its relative precision kept in the tails: there the
/// difference is taken between complementary error functions, which do not cancel.
pub fn normal_interval(lo: f64, hi: f64) -> f64 {
    const SQRT_HALF: f64 = core::f64::consts::FRAC_1_SQRT_2;
    if lo > 0.0 {
        0.5 * (libm::erfc(lo * SQRT_HALF) - libm::erfc(hi * SQRT_HALF))
    } else if hi < 0.0 {
        0.5 * (libm::erfc(-hi * SQRT_HALF) - libm::erfc(-lo * SQRT_HALF))
    } else {
        0.5 * (libm::erf(hi * SQRT_HALF) - libm::erf(lo * SQRT_HALF))
    }
}

/// Solves the symmetric positive-definite system `a x = b` by Cholesky after symmetric Jacobi
/// scaling (`D a D`, `D = diag(a)^-1/2`), which makes the factorisation insensitive to the very
/// different units of the unknowns (a focal length in mm beside a distortion in 1/mm^2).
/// Returns `None` when `a` is not positive definite to working precision.
///
/// Kept beside nalgebra's `Cholesky` for the hot paths (the attitude per frame, the spot fit
/// and the triangulation per spot) and the results that depend on its exact rounding: nalgebra
/// subtracts a dot product in its back substitution where this subtracts term by term, and has
/// no relative pivot threshold, so it would change results in the last bits and refuse
/// different near-singular systems.
pub fn solve_spd<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
    let (l, d) = cholesky_scaled(a)?;
    let mut y = [0.0; N];
    for i in 0..N {
        y[i] = b[i] * d[i];
    }
    forward_backward(&l, &mut y);
    for i in 0..N {
        y[i] *= d[i];
    }
    Some(y)
}

/// Inverse of a symmetric positive-definite matrix (Jacobi-scaled Cholesky, as [`solve_spd`]).
pub fn invert_spd<const N: usize>(a: &[[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let (l, d) = cholesky_scaled(a)?;
    let mut inv = [[0.0; N]; N];
    for j in 0..N {
        let mut e = [0.0; N];
        e[j] = 1.0;
        forward_backward(&l, &mut e);
        for i in 0..N {
            inv[i][j] = e[i] * d[i] * d[j];
        }
    }
    // A diagonal so small that its inverse overflows (found by fuzzing: a subnormal
    // information) is as singular as a zero one.
    inv.iter().flatten().all(|v| v.is_finite()).then_some(inv)
}

/// A 3x3 symmetric positive-definite matrix factored for several right-hand sides, as
/// `a = L P L^T` (unit lower `L`, pivots `P`: no square root), refused where [`solve_spd`]
/// refuses: a diagonal not positive and finite, or a pivot below `1e-14` of its diagonal
/// element (in exact arithmetic the Jacobi-scaled Cholesky's pivot threshold). It costs three
/// divisions once and each solve only multiplies (the triangulation's hot path solves two
/// systems with one matrix per spot).
#[derive(Debug, Clone, Copy)]
pub struct Spd3 {
    l10: f64,
    l20: f64,
    l21: f64,
    inv_p: [f64; 3],
}

impl Spd3 {
    /// Factors `a` (only its lower triangle is read); `None` when it is not positive definite
    /// to working precision.
    #[inline]
    pub fn new(a: &[[f64; 3]; 3]) -> Option<Self> {
        if !(0..3).all(|i| a[i][i] > 0.0 && a[i][i].is_finite()) {
            return None;
        }
        let inv_p0 = 1.0 / a[0][0];
        let l10 = a[1][0] * inv_p0;
        let l20 = a[2][0] * inv_p0;
        let p1 = a[1][1] - l10 * a[1][0];
        if !(p1 > 1e-14 * a[1][1]) {
            return None;
        }
        let inv_p1 = 1.0 / p1;
        let e21 = a[2][1] - l20 * a[1][0];
        let l21 = e21 * inv_p1;
        let p2 = a[2][2] - l20 * a[2][0] - l21 * e21;
        if !(p2 > 1e-14 * a[2][2]) {
            return None;
        }
        Some(Spd3 {
            l10,
            l20,
            l21,
            inv_p: [inv_p0, inv_p1, 1.0 / p2],
        })
    }

    /// Solves `a x = b`.
    #[inline]
    pub fn solve(&self, b: &[f64; 3]) -> [f64; 3] {
        let z0 = b[0];
        let z1 = b[1] - self.l10 * z0;
        let z2 = b[2] - self.l20 * z0 - self.l21 * z1;
        let x2 = z2 * self.inv_p[2];
        let x1 = z1 * self.inv_p[1] - self.l21 * x2;
        let x0 = z0 * self.inv_p[0] - self.l10 * x1 - self.l20 * x2;
        [x0, x1, x2]
    }
}

/// Lower Cholesky factor of `D a D` and the scaling `D`.
fn cholesky_scaled<const N: usize>(a: &[[f64; N]; N]) -> Option<([[f64; N]; N], [f64; N])> {
    let mut d = [0.0; N];
    for i in 0..N {
        if !(a[i][i] > 0.0) || !a[i][i].is_finite() {
            return None;
        }
        d[i] = 1.0 / sqrt(a[i][i]);
    }
    let mut l = [[0.0; N]; N];
    for j in 0..N {
        let mut s = a[j][j] * d[j] * d[j];
        for k in 0..j {
            s -= l[j][k] * l[j][k];
        }
        // Relative pivot threshold: the scaled diagonal is 1, so this bounds the condition
        // number of the scaled matrix near 1e14.
        if !(s > 1e-14) {
            return None;
        }
        let ljj = sqrt(s);
        l[j][j] = ljj;
        for i in (j + 1)..N {
            let mut s = a[i][j] * d[i] * d[j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            l[i][j] = s / ljj;
        }
    }
    Some((l, d))
}

fn forward_backward<const N: usize>(l: &[[f64; N]; N], y: &mut [f64; N]) {
    for i in 0..N {
        let mut s = y[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    for i in (0..N).rev() {
        let mut s = y[i];
        for k in (i + 1)..N {
            s -= l[k][i] * y[k];
        }
        y[i] = s / l[i][i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_3x3_factor_solves_as_the_general_one() {
        let a = [
            [4.0e6, 1.0e3, -2.0],
            [1.0e3, 9.0, 0.01],
            [-2.0, 0.01, 1.0e-4],
        ];
        let f = Spd3::new(&a).unwrap();
        for b in [[1.0, 2.0, 3.0], [-7.0e5, 0.25, 1.0e-6]] {
            let x = f.solve(&b);
            let y = solve_spd(&a, &b).unwrap();
            for i in 0..3 {
                assert!(
                    (x[i] - y[i]).abs() <= 1e-12 * y[i].abs().max(1e-300),
                    "{x:?} {y:?}"
                );
            }
        }
        // Refused where the general solver refuses: not positive definite, singular to
        // working precision, not finite.
        let indefinite = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let singular = [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let rank2 = [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 2.0]];
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for m in [indefinite, singular, rank2, nan] {
            assert!(Spd3::new(&m).is_none(), "{m:?}");
            assert!(solve_spd(&m, &[1.0; 3]).is_none(), "{m:?}");
        }
    }

    #[test]
    fn spd_solve_and_inverse() {
        // Badly scaled but well-conditioned after scaling.
        let a = [[4e6, 2e3, 0.0], [2e3, 3.0, 1e-3], [0.0, 1e-3, 2e-6]];
        let x = [1.0, -2.0, 3e3];
        let mut b = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                b[i] += a[i][j] * x[j];
            }
        }
        let got = solve_spd(&a, &b).unwrap();
        for i in 0..3 {
            assert!((got[i] - x[i]).abs() < 1e-9 * x[i].abs());
        }
        let inv = invert_spd(&a).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let mut s = 0.0;
                for k in 0..3 {
                    s += a[i][k] * inv[k][j];
                }
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-10);
            }
        }
        assert!(solve_spd(&[[1.0, 1.0], [1.0, 1.0]], &[1.0, 1.0]).is_none());
    }
}
