//! Distribution functions for the significance tests of the diagnosis.
//!
//! The regularised incomplete gamma functions `P(a, x)` and `Q(a, x) = 1 - P(a, x)` by their
//! power series (for `x < a + 1`) and their continued fraction (modified Lentz, otherwise), as in
//! Press et al., *Numerical Recipes*, sec. 6.2; `ln Γ` by the Lanczos approximation (g = 7, n = 9;
//! relative error below 1e-15). The χ² survival function is `Q(ν/2, x/2)`.

use crate::math;

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, nine coefficients).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection
        let pi = core::f64::consts::PI;
        return math::ln(pi / math::abs(math::sin(pi * x))) - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * math::ln(2.0 * core::f64::consts::PI) + (x + 0.5) * math::ln(t) - t + math::ln(a)
}

/// Regularised upper incomplete gamma `Q(a, x)`, `a > 0`, `x >= 0`.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if !(a > 0.0) || !(x >= 0.0) {
        return f64::NAN;
    }
    if x == 0.0 {
        return 1.0;
    }
    let lnpre = -x + a * math::ln(x) - ln_gamma(a);
    if x < a + 1.0 {
        // series for P
        let mut ap = a;
        let mut del = 1.0 / a;
        let mut sum = del;
        for _ in 0..10_000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if math::abs(del) < math::abs(sum) * 1e-16 {
                break;
            }
        }
        1.0 - sum * math::exp(lnpre)
    } else {
        // continued fraction for Q (modified Lentz)
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let fi = f64::from(i);
            let an = -fi * (fi - a);
            b += 2.0;
            d = an * d + b;
            if math::abs(d) < tiny {
                d = tiny;
            }
            c = b + an / c;
            if math::abs(c) < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if math::abs(del - 1.0) < 1e-16 {
                break;
            }
        }
        math::exp(lnpre) * h
    }
}

/// Survival function of the χ² distribution with `dof` degrees of freedom: `P(X >= x)`.
pub fn chi2_sf(x: f64, dof: f64) -> f64 {
    gamma_q(0.5 * dof, 0.5 * x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_gamma_of_integers_and_half() {
        // Γ(5) = 24, Γ(0.5) = sqrt(π), Γ(10.5)
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - core::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
        assert!((ln_gamma(171.0) - 706.573_062_245_787_4).abs() < 1e-9);
    }

    #[test]
    fn chi2_survival_matches_tables() {
        // classic critical values: P(χ²_1 >= 3.841459) = 0.05, P(χ²_10 >= 18.307038) = 0.05,
        // P(χ²_2 >= x) = exp(-x/2) exactly
        assert!((chi2_sf(3.841_459, 1.0) - 0.05).abs() < 1e-7);
        assert!((chi2_sf(18.307_038, 10.0) - 0.05).abs() < 1e-7);
        assert!((chi2_sf(6.634_897, 1.0) - 0.01).abs() < 1e-7);
        for x in [0.1, 1.0, 5.0, 30.0] {
            assert!((chi2_sf(x, 2.0) - (-x / 2.0f64).exp()).abs() < 1e-14);
        }
        // large dof against the Wilson-Hilferty approximation: 0.4973 at the mean, 6e-7 at +5 sigma
        let p = chi2_sf(5000.0, 5000.0);
        assert!((p - 0.4973).abs() < 1e-3, "{p}");
        let q = chi2_sf(5500.0, 5000.0);
        assert!(q > 2e-7 && q < 2e-6, "{q}");
        assert_eq!(chi2_sf(0.0, 3.0), 1.0);
    }
}
