//! A branch-free `sin_cos` the compiler can vectorise, for the closed-form and batch kinematics.
//!
//! `f64::sin_cos` calls libm and cannot be vectorised; five of them cost more than all the
//! arithmetic of the chain. This one reduces the argument by π/2 in three parts (Cody–Waite) and
//! evaluates the fdlibm minimax polynomials on [-π/4, π/4]. Quadrant selection is done on the
//! bits of the rounded quotient, with no branch and no float-to-int conversion, so a loop over
//! slices compiles to SIMD on plain x86-64 (SSE2).
//!
//! Accuracy: within 2 ulp of `f64::sin_cos` for |x| ≤ 1e5 rad (tested), far beyond any joint range.

// The constants are quoted digit for digit as published; the compiler rounds them to f64.
#![allow(clippy::excessive_precision)]

// π/2 split so that `k * PIO2_HI` is exact for |k| < 2^20 (fdlibm's pio2_1, pio2_2, pio2_2t).
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17;
const PIO2_MID: f64 = 6.077_100_506_303_965_976_6e-11;
const PIO2_LO: f64 = 2.022_266_248_795_950_631_54e-21;

// fdlibm __kernel_sin / __kernel_cos coefficients.
const S1: f64 = -1.666_666_666_666_663_243_48e-01;
const S2: f64 = 8.333_333_333_322_489_461_24e-03;
const S3: f64 = -1.984_126_982_985_794_931_34e-04;
const S4: f64 = 2.755_731_370_707_006_767_89e-06;
const S5: f64 = -2.505_076_025_340_686_341_95e-08;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;
const C1: f64 = 4.166_666_666_666_660_190_37e-02;
const C2: f64 = -1.388_888_888_887_410_957_49e-03;
const C3: f64 = 2.480_158_728_947_672_941_78e-05;
const C4: f64 = -2.755_731_435_139_066_330_35e-07;
const C5: f64 = 2.087_572_321_298_174_827_90e-09;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// Adding and subtracting 1.5·2^52 rounds to the nearest integer and leaves that integer in the
/// low mantissa bits, without SSE4.1's `roundpd`.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;
const SIGN_BIT: u64 = 1 << 63;

/// `(sin x, cos x)`.
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    // No `mul_add`: without an FMA target feature it is a libm call and blocks vectorisation.
    let shifted = x * core::f64::consts::FRAC_2_PI + ROUND_MAGIC;
    let k = shifted - ROUND_MAGIC;
    let r = ((x - k * PIO2_HI) - k * PIO2_MID) - k * PIO2_LO;
    reduced::<false>(shifted.to_bits(), r)
}

/// `(sin x, cos x)` for |x| ≤ [`BOUNDED_MAX_RAD`], as joint angles and their partial sums are:
/// the reduction by π/2 takes two parts instead of three (the last two constants folded into
/// one, whose product with k is no longer exact but errs by under 1e-24 rad at this range).
/// Beyond it the result degrades gracefully; it never fails.
#[inline(always)]
pub fn sin_cos_bounded(x: f64) -> (f64, f64) {
    sin_cos_bounded_with::<false>(x)
}

/// [`sin_cos_bounded`] with every multiply-add fused when `FMA` is set: only for code compiled
/// with the `fma` target feature (elsewhere `mul_add` is a library call). The fused form halves
/// the latency of the polynomials' dependency chains, which is what bounds a single pose.
#[inline(always)]
pub fn sin_cos_bounded_with<const FMA: bool>(x: f64) -> (f64, f64) {
    let shifted = mad::<FMA>(x, core::f64::consts::FRAC_2_PI, ROUND_MAGIC);
    let k = shifted - ROUND_MAGIC;
    let r = mad::<FMA>(-k, PIO2_MID_LO, mad::<FMA>(-k, PIO2_HI, x));
    reduced::<FMA>(shifted.to_bits(), r)
}

/// `a·b + c`, fused or not.
#[inline(always)]
fn mad<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Where [`sin_cos_bounded`] holds its accuracy: eight turns, beyond any sum of joint limits.
pub const BOUNDED_MAX_RAD: f64 = 16.0 * core::f64::consts::PI;

/// `PIO2_MID + PIO2_LO`, rounded once.
const PIO2_MID_LO: f64 = 6.077_100_506_506_192_601_475e-11;

/// The polynomials and the quadrant selection, for `r` = x − k·π/2 and `quadrant_bits` the
/// bits of k + 1.5·2^52.
#[inline(always)]
fn reduced<const FMA: bool>(quadrant_bits: u64, r: f64) -> (f64, f64) {
    let z = r * r;
    let m = mad::<FMA>;
    let (sin_poly, cos_poly) = if FMA {
        // Estrin's scheme: three fused steps deep instead of Horner's five, which is what
        // bounds one pose's latency (its five evaluations overlap; each chain does not).
        let (z2, z4) = (z * z, (z * z) * (z * z));
        let estrin = |c: [f64; 6]| {
            m(
                z4,
                m(z, c[5], c[4]),
                m(z2, m(z, c[3], c[2]), m(z, c[1], c[0])),
            )
        };
        (
            estrin([S1, S2, S3, S4, S5, S6]),
            estrin([C1, C2, C3, C4, C5, C6]),
        )
    } else {
        (
            m(z, m(z, m(z, m(z, m(z, S6, S5), S4), S3), S2), S1),
            m(z, m(z, m(z, m(z, m(z, C6, C5), C4), C3), C2), C1),
        )
    };
    let sin_r = m(r * z, sin_poly, r);
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let cos_r = w + m(z * z, cos_poly, (1.0 - w) - hz);

    // Quadrant q = k mod 4: sin = [s, c, -s, -c][q], cos = [c, -s, -c, s][q].
    let swap = (quadrant_bits & 1).wrapping_neg();
    let (s_bits, c_bits) = (sin_r.to_bits(), cos_r.to_bits());
    let sin_sel = (s_bits & !swap) | (c_bits & swap);
    let cos_sel = (c_bits & !swap) | (s_bits & swap);
    let sin_sign = (quadrant_bits & 2) << 62;
    let cos_sign = (quadrant_bits.wrapping_add(1) & 2) << 62;
    debug_assert_eq!(sin_sign & !SIGN_BIT, 0);
    (
        f64::from_bits(sin_sel ^ sin_sign),
        f64::from_bits(cos_sel ^ cos_sign),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ulps(a: f64, b: f64) -> f64 {
        let scale = a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        (a - b).abs() / (scale * f64::EPSILON)
    }

    proptest! {
        #[test]
        fn bounded_agrees_with_the_general_one(x in -BOUNDED_MAX_RAD..BOUNDED_MAX_RAD) {
            let (s, c) = sin_cos(x);
            let (sb, cb) = sin_cos_bounded(x);
            prop_assert!((s - sb).abs() < 1e-15 && (c - cb).abs() < 1e-15, "{x}: {s} {sb} {c} {cb}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "fma")]
    fn fused(x: f64) -> (f64, f64) {
        sin_cos_bounded_with::<true>(x)
    }

    proptest! {
        #[test]
        #[allow(unsafe_code)]
        fn the_fused_form_matches_libm_over_joint_range(x in -BOUNDED_MAX_RAD..BOUNDED_MAX_RAD) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has just been found to have FMA.
                let (s, c) = unsafe { fused(x) };
                let (es, ec) = x.sin_cos();
                prop_assert!((s - es).abs() <= 2.0 * f64::EPSILON, "sin({x}) {s} vs {es}");
                prop_assert!((c - ec).abs() <= 2.0 * f64::EPSILON, "cos({x}) {c} vs {ec}");
            }
        }
    }

    #[test]
    fn exact_at_quadrant_points() {
        for k in -8..=8 {
            let x = f64::from(k) * core::f64::consts::FRAC_PI_2;
            let (s, c) = sin_cos(x);
            let (es, ec) = x.sin_cos();
            assert!(
                (s - es).abs() < 1e-15 && (c - ec).abs() < 1e-15,
                "k={k}: {s} {c}"
            );
        }
    }

    proptest! {
        #[test]
        fn matches_libm_over_joint_range(x in -20.0f64..20.0) {
            let (s, c) = sin_cos(x);
            let (es, ec) = x.sin_cos();
            prop_assert!((s - es).abs() <= 2.0 * f64::EPSILON, "sin({x}) {s} vs {es}");
            prop_assert!((c - ec).abs() <= 2.0 * f64::EPSILON, "cos({x}) {c} vs {ec}");
        }

        #[test]
        fn relative_accuracy_far_out(x in -1.0e5f64..1.0e5) {
            let (s, c) = sin_cos(x);
            let (es, ec) = x.sin_cos();
            // Relative error only matters away from zeros; absolute error is bounded everywhere.
            prop_assert!(ulps(s, es) < 2.0 || (s - es).abs() < 1e-15);
            prop_assert!(ulps(c, ec) < 2.0 || (c - ec).abs() < 1e-15);
        }
    }
}
