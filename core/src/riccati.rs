//! Continuous-time algebraic Riccati equation (CARE):
//! Aᵀ P + P A − P B R⁻¹ Bᵀ P + Q = 0, the stabilising solution.
//!
//! Method: the matrix sign function of the Hamiltonian (Roberts 1971, with determinant
//! scaling, Byers 1987), which needs no stabilising initial gain, followed by a few
//! Newton–Kleinman steps (Kleinman 1968) that polish the result to machine precision.

use nalgebra::DMatrix;
use thiserror::Error;

use crate::linalg::{is_hurwitz, lyapunov};

/// Why no stabilising CARE solution was found.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum CareError {
    /// Shapes of A, B, Q, R do not agree.
    #[error("dimension mismatch: {0}")]
    Dimensions(String),
    /// The Hamiltonian has eigenvalues on (or too near) the imaginary axis, or (A, B) is
    /// not stabilisable: no stabilising solution exists.
    #[error("no stabilising solution: (A, B) is not stabilisable or the Hamiltonian has imaginary-axis eigenvalues")]
    NotStabilisable,
}

/// Dimensions agree and every entry is finite (nalgebra's decompositions need not terminate
/// on a non-finite matrix); returns n.
fn check_inputs(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<usize, CareError> {
    let n = a.nrows();
    let m = b.ncols();
    if !a.is_square() || b.nrows() != n || q.shape() != (n, n) || r.shape() != (m, m) {
        return Err(CareError::Dimensions(format!(
            "A {:?}, B {:?}, Q {:?}, R {:?}",
            a.shape(),
            b.shape(),
            q.shape(),
            r.shape()
        )));
    }
    if ![a, b, q, r].iter().all(|m| m.iter().all(|v| v.is_finite())) {
        return Err(CareError::NotStabilisable);
    }
    Ok(n)
}

/// The matrix sign of the 2n × 2n Hamiltonian `h` (Newton's iteration with determinant
/// scaling, at most 100 steps).
fn sign(h: DMatrix<f64>, n: usize) -> Result<DMatrix<f64>, CareError> {
    let mut z = h;
    for _ in 0..100 {
        let lu = z.clone().lu();
        let det = lu.determinant();
        let zi = lu.try_inverse().ok_or(CareError::NotStabilisable)?;
        if !det.is_finite() || det == 0.0 {
            return Err(CareError::NotStabilisable);
        }
        let c = det.abs().powf(1.0 / (2.0 * n as f64));
        let next = (&z / c + &zi * c) * 0.5;
        let diff = (&next - &z).norm();
        let scale = next.norm();
        z = next;
        if !z.iter().all(|v| v.is_finite()) {
            return Err(CareError::NotStabilisable);
        }
        if diff <= 1e-12 * scale {
            return Ok(z);
        }
    }
    Err(CareError::NotStabilisable)
}

/// The stabilising solution P (symmetric) of the CARE.
pub fn care(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<DMatrix<f64>, CareError> {
    let n = check_inputs(a, b, q, r)?;
    let r_inv = r.clone().try_inverse().ok_or(CareError::NotStabilisable)?;
    let g = b * &r_inv * b.transpose();
    let mut h = DMatrix::<f64>::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(&(-&g));
    h.view_mut((n, 0), (n, n)).copy_from(&(-q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));

    let z = sign(h, n)?;
    // (sign(H) + I) [I; P] = 0  =>  [W12; W22 + I] P = -[W11 + I; W21].
    let eye = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n)).copy_from(&z.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n)).copy_from(&(z.view((n, n), (n, n)) + &eye));
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(z.view((0, 0), (n, n)) + &eye)));
    rhs.view_mut((n, 0), (n, n)).copy_from(&(-z.view((n, 0), (n, n))));
    let svd = crate::linalg::svd(lhs).ok_or(CareError::NotStabilisable)?;
    let mut p = svd.solve(&rhs, 1e-13).map_err(|_| CareError::NotStabilisable)?;
    p = (&p + p.transpose()) * 0.5;

    // Newton–Kleinman polish: K = R⁻¹BᵀP; (A−BK)ᵀP' + P'(A−BK) + Q + KᵀRK = 0.
    for _ in 0..3 {
        let k = &r_inv * b.transpose() * &p;
        let acl = a - b * &k;
        if !is_hurwitz(&acl) {
            return Err(CareError::NotStabilisable);
        }
        let qk = q + k.transpose() * r * &k;
        match lyapunov(&acl, &qk) {
            Some(next) => p = next,
            None => return Err(CareError::NotStabilisable),
        }
    }
    let k = &r_inv * b.transpose() * &p;
    if !is_hurwitz(&(a - b * k)) {
        return Err(CareError::NotStabilisable);
    }
    Ok(p)
}

/// The CARE residual ‖AᵀP + PA − PBR⁻¹BᵀP + Q‖_F.
pub fn care_residual(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>, p: &DMatrix<f64>) -> f64 {
    let r_inv = r.clone().try_inverse().unwrap_or_else(|| r.clone());
    (a.transpose() * p + p * a - p * b * r_inv * b.transpose() * p + q).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(r: usize, c: usize, v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(r, c, v)
    }

    #[test]
    fn scalar_closed_form() {
        // p = r (a + sqrt(a² + b² q / r)) / b²
        for &(a, b, q, r) in &[(1.0, 1.0, 1.0, 1.0), (-2.0, 0.5, 3.0, 2.0), (0.3, 2.0, 0.1, 5.0)] {
            let p = care(&m(1, 1, &[a]), &m(1, 1, &[b]), &m(1, 1, &[q]), &m(1, 1, &[r])).unwrap();
            let want = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!(
                (p[(0, 0)] - want).abs() < 1e-10 * want.abs().max(1.0),
                "{} vs {want}",
                p[(0, 0)]
            );
        }
    }

    #[test]
    fn double_integrator_closed_form() {
        // P = [[√3, 1], [1, √3]] for A = [[0,1],[0,0]], B = [0;1], Q = I, R = 1.
        let p = care(
            &m(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            &m(2, 1, &[0.0, 1.0]),
            &DMatrix::identity(2, 2),
            &m(1, 1, &[1.0]),
        )
        .unwrap();
        let s3 = 3f64.sqrt();
        let want = m(2, 2, &[s3, 1.0, 1.0, s3]);
        assert!((p - want).amax() < 1e-10);
    }

    #[test]
    fn unstable_open_loop_four_states_has_small_residual() {
        let a = m(
            4,
            4,
            &[
                0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 3.0, -0.5,
            ],
        );
        let b = m(4, 2, &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let q = DMatrix::identity(4, 4);
        let r = m(2, 2, &[1.0, 0.2, 0.2, 2.0]);
        let p = care(&a, &b, &q, &r).unwrap();
        assert!(care_residual(&a, &b, &q, &r, &p) < 1e-9);
        assert!(crate::linalg::is_spd(&((&p + p.transpose()) * 0.5)));
    }

    #[test]
    fn unstabilisable_is_an_error() {
        // x' = x, no input: no stabilising solution.
        let e = care(&m(1, 1, &[1.0]), &m(1, 1, &[0.0]), &m(1, 1, &[1.0]), &m(1, 1, &[1.0]));
        assert_eq!(e, Err(CareError::NotStabilisable));
    }

    #[test]
    fn repeated_eigenvalues_solve_to_the_closed_form() {
        // A = −I₈, B = 1 (ones), Q = I, R = 1: P = ½(I − uuᵀ) + p uuᵀ with u = 1/√8 and
        // −2p − 8p² + 1 = 0, p = ¼, so P = ½I − (1/32)·11ᵀ. The closed loop −I − 11ᵀP has seven
        // eigenvalues at −1: nalgebra's Schur iteration never returned on it.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let b = DMatrix::from_element(8, 1, 1.0);
            tx.send(care(
                &-DMatrix::<f64>::identity(8, 8),
                &b,
                &DMatrix::identity(8, 8),
                &m(1, 1, &[1.0]),
            ))
            .ok()
        });
        let p = rx
            .recv_timeout(std::time::Duration::from_secs(5))
            .expect("the CARE of −I₈ returns within 5 s")
            .unwrap();
        let want = DMatrix::<f64>::identity(8, 8) * 0.5 - DMatrix::from_element(8, 8, 1.0 / 32.0);
        assert!((&p - &want).amax() < 1e-12, "{p}");
    }
}
