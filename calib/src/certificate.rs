//! Global-optimality certificate for the hand-eye rotation.
//!
//! The rotation problem `min_R f(R) = Σ_k ‖R_A,k R − R R_B,k‖²_F` over SO(3) is a quadratic
//! `rᵀQr` in `r = vec(R)`. Its Shor relaxation lifts `z = [r; h]` to `Z = zzᵀ ⪰ 0` (10 × 10)
//! with the SO(3) constraints written as linear equations in `Z`: `h² = 1`, column and row
//! orthonormality (`c_iᵀc_j = δ_ij h²`, `r_iᵀr_j = δ_ij h²`) and handedness
//! (`c_i × c_j = h c_k`). The SDP (solved with clarabel) gives a lower bound `d*` on the global
//! minimum. A local solution `R̂` (polished on `f` from the solver's rotation) is certified
//! globally optimal when `f(R̂) − d*` is zero within tolerance; the relaxation is tight when the
//! optimal `Z` has rank one.

use crate::handeye::{motions, HandEyeOptions, Setup};
use crate::lm::{minimize, LmOptions};
use crate::se3::{project_to_so3, rmat};
use crate::CalibError;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, SMatrix, UnitQuaternion, Vector3};
use serde::Serialize;

type Mat9 = SMatrix<f64, 9, 9>;

/// The certificate of the rotation of `T_flange_camera` / `T_base_camera`.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// The SDP optimum has rank one (second eigenvalue / first below 1e-5).
    pub tight: bool,
    /// `f(R̂) − d*` within tolerance: the polished rotation is the global minimum.
    pub certified: bool,
    /// `f(R̂) − d*` (dimensionless; f is a sum of squared Frobenius norms).
    pub duality_gap: f64,
    /// `(f(R̂) − d*) / max(f(R̂), 1e-12)`.
    pub relative_gap: f64,
    /// `f(R̂)` at the locally polished rotation.
    pub local_cost: f64,
    /// `d*`, the SDP lower bound (clarabel's dual objective).
    pub lower_bound: f64,
    /// λ₂/λ₁ of the optimal `Z`.
    pub rank_ratio: f64,
    /// Angle between the solution's rotation and the certified global minimiser (deg).
    pub solution_deviation_deg: f64,
    /// Motion pairs in the cost.
    pub motions: usize,
}

fn m_block(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Mat9 {
    // vec(A R − R B) = (I⊗A − Bᵀ⊗I) vec R (column-major vec).
    let mut m = Mat9::zeros();
    for bi in 0..3 {
        for bj in 0..3 {
            for i in 0..3 {
                for j in 0..3 {
                    let v = if bi == bj { a[(i, j)] } else { 0.0 }
                        - if i == j { b[(bj, bi)] } else { 0.0 };
                    m[(3 * bi + i, 3 * bj + j)] = v;
                }
            }
        }
    }
    m
}

fn cost(q: &Mat9, r: &Matrix3<f64>) -> f64 {
    let v = SMatrix::<f64, 9, 1>::from_column_slice(r.as_slice());
    (v.transpose() * q * v)[(0, 0)]
}

/// Index of Z(i, j), i ≤ j, in clarabel's column-wise upper-triangle vector.
fn tri(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    j * (j + 1) / 2 + i
}

/// Coefficient vector c with cᵀx = tr(C Z) for symmetric C given as (i, j, value) terms of
/// Σ value·Z(i, j).
fn lin(terms: &[(usize, usize, f64)], n: usize) -> Vec<f64> {
    let mut c = vec![0.0; n * (n + 1) / 2];
    for &(i, j, v) in terms {
        c[tri(i, j)] += v;
    }
    c
}

/// Certify the rotation of a hand-eye solution (`x` = `T_flange_camera` or `T_base_camera`).
pub fn certify(
    setup: Setup,
    t_base_flange: &[Isometry3<f64>],
    t_camera_target: &[Isometry3<f64>],
    x: &Isometry3<f64>,
    opts: &HandEyeOptions,
) -> Result<Certificate, CalibError> {
    let a: Vec<Isometry3<f64>> = t_base_flange.iter().map(|f| setup.a(f)).collect();
    let (ms, _) = motions(&a, t_camera_target, opts);
    if ms.is_empty() {
        return Err(CalibError::Degenerate(
            "no usable motion pairs for the certificate".into(),
        ));
    }
    let mut q = Mat9::zeros();
    for mo in &ms {
        let m = m_block(&rmat(&mo.a), &rmat(&mo.b));
        q += m.transpose() * m;
    }
    // Normalise the cost scale for the interior-point solver.
    let scale = ms.len() as f64;
    let qs = q / scale;

    // Local polish of f from the solution's rotation.
    let r0 = rmat(x);
    let res = |r: &Matrix3<f64>| -> DVector<f64> {
        let mut out = DVector::zeros(9 * ms.len());
        for (k, mo) in ms.iter().enumerate() {
            let e = rmat(&mo.a) * r - r * rmat(&mo.b);
            out.rows_mut(9 * k, 9).copy_from_slice(e.as_slice());
        }
        out
    };
    let retract = |r: &Matrix3<f64>, d: &[f64]| -> Matrix3<f64> {
        r * UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]))
            .to_rotation_matrix()
            .matrix()
    };
    let polished = minimize(
        r0,
        3,
        res,
        retract,
        &LmOptions {
            max_iter: 50,
            h: 1e-7,
            ..Default::default()
        },
    )
    .state;
    let polished = project_to_so3(&polished);
    let local_cost = cost(&qs, &polished);

    // SDP: variables are the upper triangle of Z (10 × 10).
    let n = 10;
    let nv = n * (n + 1) / 2;
    let mut objective = Vec::new();
    for i in 0..9 {
        for j in i..9 {
            let v = if i == j { qs[(i, i)] } else { 2.0 * qs[(i, j)] };
            if v != 0.0 {
                objective.push((i, j, v));
            }
        }
    }
    let c = lin(&objective, n);
    let h = 9;
    let col = |i: usize, a: usize| 3 * i + a; // entry a of column i of R
    let row = |i: usize, a: usize| 3 * a + i; // entry a of row i of R
    let mut eqs: Vec<(Vec<f64>, f64)> = vec![(lin(&[(h, h, 1.0)], n), 1.0)];
    for i in 0..3 {
        for j in i..3 {
            let d = if i == j { 1.0 } else { 0.0 };
            let mut tc: Vec<(usize, usize, f64)> =
                (0..3).map(|a| (col(i, a), col(j, a), 1.0)).collect();
            tc.push((h, h, -d));
            eqs.push((lin(&tc, n), 0.0));
            let mut tr: Vec<(usize, usize, f64)> =
                (0..3).map(|a| (row(i, a), row(j, a), 1.0)).collect();
            tr.push((h, h, -d));
            eqs.push((lin(&tr, n), 0.0));
        }
    }
    for (i, j, k) in [(0, 1, 2), (1, 2, 0), (2, 0, 1)] {
        for (a, b, m) in [(1, 2, 0), (2, 0, 1), (0, 1, 2)] {
            // (c_i × c_j)_m = c_i[a] c_j[b] − c_i[b] c_j[a] = h c_k[m]
            let t = [
                (col(i, a), col(j, b), 1.0),
                (col(i, b), col(j, a), -1.0),
                (h, col(k, m), -1.0),
            ];
            eqs.push((lin(&t, n), 0.0));
        }
    }
    let ne = eqs.len();
    // Rows: ne equalities, then the PSD cone s = svec(Z) (off-diagonals scaled by √2).
    let mut dense = DMatrix::<f64>::zeros(ne + nv, nv);
    let mut b = vec![0.0; ne + nv];
    for (r, (coef, rhs)) in eqs.iter().enumerate() {
        for (k, v) in coef.iter().enumerate() {
            dense[(r, k)] = *v;
        }
        b[r] = *rhs;
    }
    for j in 0..n {
        for i in 0..=j {
            let k = tri(i, j);
            dense[(ne + k, k)] = if i == j {
                -1.0
            } else {
                -std::f64::consts::SQRT_2
            };
        }
    }
    let mut colptr = vec![0usize];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for jcol in 0..nv {
        for irow in 0..ne + nv {
            let v = dense[(irow, jcol)];
            if v != 0.0 {
                rowval.push(irow);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    let amat = CscMatrix::new(ne + nv, nv, colptr, rowval, nzval);
    let p = CscMatrix::zeros((nv, nv));
    let cones = [
        SupportedConeT::ZeroConeT(ne),
        SupportedConeT::PSDTriangleConeT(n),
    ];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .max_iter(200)
        .build()
        .map_err(|e| CalibError::Solver(format!("clarabel settings: {e:?}")))?;
    let mut solver = DefaultSolver::new(&p, &c, &amat, &b, &cones, settings)
        .map_err(|e| CalibError::Solver(format!("clarabel setup: {e:?}")))?;
    solver.solve();
    let sol = &solver.solution;
    if !matches!(
        sol.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return Err(CalibError::Solver(format!("clarabel: {:?}", sol.status)));
    }
    let mut z = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        for i in 0..=j {
            z[(i, j)] = sol.x[tri(i, j)];
            z[(j, i)] = sol.x[tri(i, j)];
        }
    }
    let eig = z.symmetric_eigen();
    let mut ev: Vec<(f64, usize)> = eig.eigenvalues.iter().copied().zip(0..n).collect();
    ev.sort_by(|a, b| b.0.total_cmp(&a.0));
    let rank_ratio = (ev[1].0.max(0.0)) / ev[0].0.max(1e-300);
    let v = eig.eigenvectors.column(ev[0].1) * ev[0].0.max(0.0).sqrt();
    let v = if v[h] < 0.0 { -v } else { v };
    let r_sdp = project_to_so3(&Matrix3::from_column_slice(&v.as_slice()[0..9]));
    let lower = sol.obj_val_dual.min(sol.obj_val);
    let gap = local_cost - lower;
    let rel = gap / local_cost.max(1e-12);
    let tight = rank_ratio < 1e-5;
    let certified = gap <= 1e-7 + 1e-5 * local_cost;
    // The certified minimiser: the polished rotation when certified, else the SDP's rotation.
    let global = if certified { polished } else { r_sdp };
    let dev = crate::se3::rot_from_matrix(&(rmat(x).transpose() * global))
        .angle()
        .to_degrees();
    Ok(Certificate {
        tight,
        certified,
        duality_gap: gap * scale,
        relative_gap: rel,
        local_cost: local_cost * scale,
        lower_bound: lower * scale,
        rank_ratio,
        solution_deviation_deg: dev,
        motions: ms.len(),
    })
}
