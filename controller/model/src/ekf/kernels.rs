//! The covariance steps, written for the filter's structure instead of dense
//! products: every parameter state enters one acceleration row, `H` picks two states.

// The covariance kernels index rows and columns of fixed arrays by design: the
// indices are the structure (which rows of F change), iterators would hide it.
#![allow(clippy::needless_range_loop, clippy::manual_memcpy)]

use super::config::{MAX_STATES, Mat, Vect};

/// `a · P[j]` over the entries `a` can have: `a`'s column 2 is zero (ψ does not
/// enter the dynamics) and a row has parameter entries at every other index
/// from `first` on (pitch parameters at even indices, yaw at odd).
#[inline(always)]
fn row_dot<const N: usize>(a: &Vect, row: &Vect, first: usize) -> f64 {
    let mut s = a[0] * row[0] + a[1] * row[1] + a[3] * row[3];
    let mut k = first;
    while k < N {
        s += a[k] * row[k];
        k += 2;
    }
    s
}

/// `P ← F P Fᵀ` with `F = I + A h`, where `A`'s rows 0 and 2 are the unit rows
/// `θ̇`, `ψ̇`, rows 1 and 3 are `a1`, `a3`, and the parameter rows are zero.
/// `F P` changes rows 0–3 only, `(F P) Fᵀ` columns 0–3 only, and the result is
/// symmetric: rows 0–3 of `F P` are computed (from a few scaled rows of `P`), then
/// the 4×4 block of `(F P) Fᵀ` on and above the diagonal, and the rest mirrored.
pub(super) fn predict_cov<const N: usize>(p: &mut Mat, a1: &Vect, a3: &Vect, h: f64) {
    debug_assert!(a1[2] == 0.0 && a3[2] == 0.0);
    debug_assert!((4..N).all(|k| if k % 2 == 0 {
        a3[k] == 0.0
    } else {
        a1[k] == 0.0
    }));
    // M = F P, rows 0–3. (A P)[1] = Σ_k a1[k]·P[k] over a1's entries: whole
    // rows scaled and added (contiguous, so it vectorises), the same for row 3.
    let (mut ap1, mut ap3) = ([0.0; MAX_STATES], [0.0; MAX_STATES]);
    for k in [0, 1, 3] {
        for j in 0..N {
            ap1[j] += a1[k] * p[k][j];
            ap3[j] += a3[k] * p[k][j];
        }
    }
    for k in (4..N).step_by(2) {
        for j in 0..N {
            ap1[j] += a1[k] * p[k][j];
            ap3[j] += a3[k + 1] * p[k + 1][j];
        }
    }
    let mut m = [[0.0; MAX_STATES]; 4];
    for j in 0..N {
        m[0][j] = p[0][j] + h * p[1][j];
        m[1][j] = p[1][j] + h * ap1[j];
        m[2][j] = p[2][j] + h * p[3][j];
        m[3][j] = p[3][j] + h * ap3[j];
    }
    // Columns 4.. of M Fᵀ are M's: final for rows 0–3, mirrored into the rest.
    for i in 0..4 {
        for j in 4..N {
            p[i][j] = m[i][j];
            p[j][i] = m[i][j];
        }
    }
    // The 4×4 block of M Fᵀ: column 0 adds h·column 1, column 2 adds h·column 3,
    // columns 1 and 3 add h·(M a1), h·(M a3).
    for i in 0..4 {
        let mi = &m[i];
        for j in i..4 {
            let v = match j {
                0 => mi[0] + h * mi[1],
                1 => mi[1] + h * row_dot::<N>(a1, mi, 4),
                2 => mi[2] + h * mi[3],
                _ => mi[3] + h * row_dot::<N>(a3, mi, 5),
            };
            p[i][j] = v;
            p[j][i] = v;
        }
    }
}

/// Joseph form `(I−KH) P (I−KH)ᵀ + K R Kᵀ`, expanded with `H`'s structure:
/// `P + K S Kᵀ − K (PHᵀ)ᵀ − PHᵀ Kᵀ`, grouped per entry as
/// `P_ij + (K S − PHᵀ)_i · K_j − K_i · (PHᵀ)_j`. It keeps `P` symmetric positive
/// semi-definite for any `K` (the parameter rows of `K` are zero while learning
/// is paused). Computed on the upper triangle and mirrored.
pub(super) fn update_cov<const N: usize>(p: &mut Mat, pht: &[Vect; 2], k: &[Vect; 2], s: [f64; 3]) {
    let [s00, s01, s11] = s;
    for i in 0..N {
        let (ki0, ki1) = (k[0][i], k[1][i]);
        let w0 = ki0 * s00 + ki1 * s01 - pht[0][i];
        let w1 = ki0 * s01 + ki1 * s11 - pht[1][i];
        for j in i..N {
            p[i][j] += (w0 * k[0][j] + w1 * k[1][j]) - (ki0 * pht[0][j] + ki1 * pht[1][j]);
        }
        for j in (i + 1)..N {
            p[j][i] = p[i][j];
        }
    }
}
