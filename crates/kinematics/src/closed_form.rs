//! The fast path: 0T1..0T5 in closed form, one pose or a structure-of-arrays batch.
//!
//! Multiplying eqs. (1)–(5) out (see the crate docs for the derivation and the printed
//! equations' errata), every rotation below the swing is about the same axis, so the frames
//! depend only on θ1 and on the partial sums θ2, θ2+θ3, θ2+θ3+θ4, θ2+…+θ5. With
//! (s, c) = sin/cos of the partial sum ending at joint k ≥ 3,
//!
//! ```text
//! 0R2 = [[-c1·c2, -c1·s2, -s1], [-s2, c2, 0], [s1·c2, s1·s2, -c1]]
//! 0Rk = [[ c1·s,  -c1·c,  -s1], [-c,  -s, 0], [-s1·s,  s1·c,  -c1]]
//! ```
//!
//! and the origins follow from the swing-plane origins o_k (frame-1 coordinates)
//! o3 = p2 + (−c2·X3 − s2·Y3, −s2·X3 + c2·Y3, −Z3), o4 = o3 + (s23·X4 − c23·Y4, −c23·X4 − s23·Y4, −Z4),
//! o5 = o4 + (s234·X5 − c234·Y5, −c234·X5 − s234·Y5, −Z5), mapped to the base by p1 + 0R1·o.

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};

use crate::Pose;
use crate::chain::{JOINT_COUNT, JointAngles, Offsets};
use crate::trig::sin_cos_bounded_with;

/// sin/cos of θ1 and of the four partial sums θ2.., the only trigonometry the chain needs.
#[derive(Clone, Copy, Debug)]
struct ChainTrig {
    s1: f64,
    c1: f64,
    /// (sin, cos) of θ2, θ2+θ3, θ2+θ3+θ4, θ2+θ3+θ4+θ5.
    partial: [(f64, f64); 4],
}

impl ChainTrig {
    /// One evaluation after the other: in a batch the compiler vectorises across poses (lanes
    /// hold the same angle of neighbouring poses). Putting a single pose's five evaluations
    /// side by side instead was measured slower, and broke the batch's vectorisation.
    /// `FMA` fuses the polynomials' multiply-adds (only where the `fma` feature is enabled).
    #[inline(always)]
    fn new<const FMA: bool>(t: &JointAngles) -> Self {
        let sin_cos = sin_cos_bounded_with::<FMA>;
        let (s1, c1) = sin_cos(t[0]);
        let t23 = t[1] + t[2];
        let t234 = t23 + t[3];
        let t2345 = t234 + t[4];
        Self {
            s1,
            c1,
            partial: [sin_cos(t[1]), sin_cos(t23), sin_cos(t234), sin_cos(t2345)],
        }
    }
}

/// Frame-1 (swing) coordinates → base coordinates.
#[inline(always)]
fn swing_to_base(tr: &ChainTrig, p1: &Vector3<f64>, o: [f64; 3]) -> [f64; 3] {
    [
        p1.x + tr.c1 * o[0] + tr.s1 * o[2],
        p1.y + o[1],
        p1.z - tr.s1 * o[0] + tr.c1 * o[2],
    ]
}

/// Rotation of frame k ≥ 3 given the sin/cos of its partial sum.
#[inline(always)]
fn distal_rotation(tr: &ChainTrig, (s, c): (f64, f64)) -> [f64; 9] {
    let (s1, c1) = (tr.s1, tr.c1);
    [c1 * s, -c1 * c, -s1, -c, -s, 0.0, -s1 * s, s1 * c, -c1]
}

/// Adds offset `p` (in frame k−1, k ≥ 4) rotated by frame k−1's in-plane rotation.
#[inline(always)]
fn step_distal(o: [f64; 3], (s, c): (f64, f64), p: &Vector3<f64>) -> [f64; 3] {
    [
        o[0] + s * p.x - c * p.y,
        o[1] - c * p.x - s * p.y,
        o[2] - p.z,
    ]
}

fn pose(rot_row_major: [f64; 9], origin: [f64; 3]) -> Pose {
    let r = rot_row_major;
    let m = Matrix3::new(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]);
    Pose::from_parts(
        Translation3::new(origin[0], origin[1], origin[2]),
        Rotation3::from_matrix_unchecked(m),
    )
}

/// Frame-1 origins o2..o5.
#[inline(always)]
fn swing_plane_origins(tr: &ChainTrig, off: &Offsets) -> [[f64; 3]; 4] {
    let (s2, c2) = tr.partial[0];
    let p2 = &off[1];
    let p3 = &off[2];
    let o2 = [p2.x, p2.y, p2.z];
    let o3 = [
        o2[0] - c2 * p3.x - s2 * p3.y,
        o2[1] - s2 * p3.x + c2 * p3.y,
        o2[2] - p3.z,
    ];
    let o4 = step_distal(o3, tr.partial[1], &off[3]);
    let o5 = step_distal(o4, tr.partial[2], &off[4]);
    [o2, o3, o4, o5]
}

/// 0T5, the upper fingertip frame, in closed form: scalar, with fused multiply-adds where the
/// CPU has FMA (picked at run time). (Running one pose's five `sin_cos` in AVX-512 lanes was
/// measured: 0.76× the matrix product against 0.44× for the scalar form without FMA.)
#[allow(unsafe_code)]
pub fn base_from_upper_tip(joints_rad: &JointAngles, offsets_m: &Offsets) -> Pose {
    #[cfg(target_arch = "x86_64")]
    if SimdPath::Avx2.is_available() {
        // SAFETY: `is_available` has just confirmed that this CPU has AVX2 and FMA.
        return unsafe { upper_tip_fma(joints_rad, offsets_m) };
    }
    upper_tip(ChainTrig::new::<false>(joints_rad), offsets_m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn upper_tip_fma(joints_rad: &JointAngles, offsets_m: &Offsets) -> Pose {
    upper_tip(ChainTrig::new::<true>(joints_rad), offsets_m)
}

#[inline(always)]
fn upper_tip(tr: ChainTrig, offsets_m: &Offsets) -> Pose {
    let [.., o5] = swing_plane_origins(&tr, offsets_m);
    pose(
        distal_rotation(&tr, tr.partial[3]),
        swing_to_base(&tr, &offsets_m[0], o5),
    )
}

/// 0T1..0T5 in closed form (index i holds 0T(i+1)).
pub fn all_frames(joints_rad: &JointAngles, offsets_m: &Offsets) -> [Pose; JOINT_COUNT] {
    let tr = ChainTrig::new::<false>(joints_rad);
    let (s1, c1) = (tr.s1, tr.c1);
    let (s2, c2) = tr.partial[0];
    let [o2, o3, o4, o5] = swing_plane_origins(&tr, offsets_m);
    let p1 = &offsets_m[0];
    [
        pose(
            [c1, 0.0, s1, 0.0, 1.0, 0.0, -s1, 0.0, c1],
            [p1.x, p1.y, p1.z],
        ),
        pose(
            [-c1 * c2, -c1 * s2, -s1, -s2, c2, 0.0, s1 * c2, s1 * s2, -c1],
            swing_to_base(&tr, p1, o2),
        ),
        pose(
            distal_rotation(&tr, tr.partial[1]),
            swing_to_base(&tr, p1, o3),
        ),
        pose(
            distal_rotation(&tr, tr.partial[2]),
            swing_to_base(&tr, p1, o4),
        ),
        pose(
            distal_rotation(&tr, tr.partial[3]),
            swing_to_base(&tr, p1, o5),
        ),
    ]
}

/// A batch of joint vectors as structure of arrays: `theta_rad[j][i]` is joint j of pose i.
#[derive(Clone, Debug, Default)]
pub struct JointBatch {
    pub theta_rad: [Vec<f64>; JOINT_COUNT],
}

impl JointBatch {
    /// Number of poses; the five columns must have equal length.
    pub fn len(&self) -> usize {
        self.theta_rad[0].len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends one joint vector.
    pub fn push(&mut self, joints_rad: &JointAngles) {
        for (column, value) in self.theta_rad.iter_mut().zip(joints_rad) {
            column.push(*value);
        }
    }
}

/// 0T5 for a batch, as structure of arrays: `rotation[r*3+c][i]`, `translation_m[r][i]`.
#[derive(Clone, Debug, Default)]
pub struct PoseBatch {
    pub rotation: [Vec<f64>; 9],
    pub translation_m: [Vec<f64>; 3],
}

impl PoseBatch {
    /// The i-th pose, for checking and for callers that want one.
    pub fn get(&self, i: usize) -> Option<Pose> {
        let t = [
            *self.translation_m[0].get(i)?,
            *self.translation_m[1].get(i)?,
            *self.translation_m[2].get(i)?,
        ];
        let mut r = [0.0; 9];
        for (dst, column) in r.iter_mut().zip(&self.rotation) {
            *dst = *column.get(i)?;
        }
        Some(pose(r, t))
    }

    fn resize(&mut self, len: usize) {
        for column in self
            .rotation
            .iter_mut()
            .chain(self.translation_m.iter_mut())
        {
            column.resize(len, 0.0);
        }
    }
}

/// The instruction sets the batch kernel is compiled for, chosen at run time from what the
/// CPU has: the binary stays portable (baseline x86-64) and still uses AVX2 or AVX-512 where
/// they are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimdPath {
    /// The build's baseline (SSE2 on x86-64; whatever the target has elsewhere).
    Portable,
    /// AVX2 and FMA: four poses a step.
    Avx2,
    /// AVX-512 (F, DQ, VL): eight poses a step.
    Avx512,
}

impl SimdPath {
    /// The widest path this CPU runs (the detection is cached by the standard library: a
    /// load and a test, no allocation, fit for the control loop).
    pub fn detected() -> Self {
        if Self::Avx512.is_available() {
            Self::Avx512
        } else if Self::Avx2.is_available() {
            Self::Avx2
        } else {
            Self::Portable
        }
    }

    /// Whether this CPU runs the path.
    pub fn is_available(self) -> bool {
        match self {
            Self::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => {
                Self::Avx2.is_available()
                    && std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Every path this CPU runs, narrowest first.
    pub fn available() -> Vec<Self> {
        [Self::Portable, Self::Avx2, Self::Avx512]
            .into_iter()
            .filter(|p| p.is_available())
            .collect()
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }
}

/// 0T5 for every pose of the batch, on the widest SIMD path the CPU has. Reuses `out`'s
/// buffers: no allocation once they are sized.
pub fn base_from_upper_tip_batch(joints: &JointBatch, offsets_m: &Offsets, out: &mut PoseBatch) {
    base_from_upper_tip_batch_on(SimdPath::detected(), joints, offsets_m, out);
}

/// As [`base_from_upper_tip_batch`] on a chosen path; a path this CPU lacks runs the portable
/// one instead. Returns the path that ran.
#[allow(unsafe_code)]
pub fn base_from_upper_tip_batch_on(
    path: SimdPath,
    joints: &JointBatch,
    offsets_m: &Offsets,
    out: &mut PoseBatch,
) -> SimdPath {
    let path = if path.is_available() {
        path
    } else {
        SimdPath::Portable
    };
    match path {
        SimdPath::Portable => batch_kernel::<false>(joints, offsets_m, out),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `available` has just confirmed that this CPU has AVX2 and FMA.
        SimdPath::Avx2 => unsafe { batch_avx2(joints, offsets_m, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `available` has just confirmed that this CPU has AVX-512 F, DQ and VL.
        SimdPath::Avx512 => unsafe { batch_avx512(joints, offsets_m, out) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => batch_kernel::<false>(joints, offsets_m, out),
    }
    path
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn batch_avx2(joints: &JointBatch, offsets_m: &Offsets, out: &mut PoseBatch) {
    batch_kernel::<true>(joints, offsets_m, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
fn batch_avx512(joints: &JointBatch, offsets_m: &Offsets, out: &mut PoseBatch) {
    batch_kernel::<true>(joints, offsets_m, out);
}

/// The batch loop, compiled once per path: branch-free and fully inlined so that the
/// compiler vectorises it for whatever features the caller enables.
#[inline(always)]
fn batch_kernel<const FMA: bool>(joints: &JointBatch, offsets_m: &Offsets, out: &mut PoseBatch) {
    let n = joints.theta_rad.iter().map(Vec::len).min().unwrap_or(0);
    out.resize(n);
    let [t1, t2, t3, t4, t5] = &joints.theta_rad;
    let (t1, t2, t3, t4, t5) = (&t1[..n], &t2[..n], &t3[..n], &t4[..n], &t5[..n]);
    let [r0, r1, r2, r3, r4, r5, r6, r7, r8] = &mut out.rotation;
    let (r0, r1, r2, r3, r4, r5, r6, r7, r8) = (
        &mut r0[..n],
        &mut r1[..n],
        &mut r2[..n],
        &mut r3[..n],
        &mut r4[..n],
        &mut r5[..n],
        &mut r6[..n],
        &mut r7[..n],
        &mut r8[..n],
    );
    let [x, y, z] = &mut out.translation_m;
    let (x, y, z) = (&mut x[..n], &mut y[..n], &mut z[..n]);
    for i in 0..n {
        let tr = ChainTrig::new::<FMA>(&[t1[i], t2[i], t3[i], t4[i], t5[i]]);
        let [.., o5] = swing_plane_origins(&tr, offsets_m);
        let p = swing_to_base(&tr, &offsets_m[0], o5);
        let r = distal_rotation(&tr, tr.partial[3]);
        r0[i] = r[0];
        r1[i] = r[1];
        r2[i] = r[2];
        r3[i] = r[3];
        r4[i] = r[4];
        r5[i] = r[5];
        r6[i] = r[6];
        r7[i] = r[7];
        r8[i] = r[8];
        x[i] = p[0];
        y[i] = p[1];
        z[i] = p[2];
    }
}

#[cfg(test)]
mod printed;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::{all_frames_product, base_from_upper_tip_product};
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    pub(super) fn max_abs_diff(a: &Matrix4<f64>, b: &Matrix4<f64>) -> f64 {
        (a - b).abs().max()
    }

    pub(super) fn arb_joints() -> impl Strategy<Value = JointAngles> {
        proptest::array::uniform5(-2.0 * std::f64::consts::PI..2.0 * std::f64::consts::PI)
    }

    pub(super) fn arb_offsets() -> impl Strategy<Value = Offsets> {
        proptest::array::uniform5(proptest::array::uniform3(-2.0f64..2.0))
            .prop_map(|o| o.map(|v| Vector3::new(v[0], v[1], v[2])))
    }

    proptest! {
        #[test]
        fn upper_tip_matches_matrix_product(j in arb_joints(), off in arb_offsets()) {
            let fast = base_from_upper_tip(&j, &off).to_homogeneous();
            let reference = base_from_upper_tip_product(&j, &off);
            prop_assert!(max_abs_diff(&fast, &reference) < 1e-12, "{fast} vs {reference}");
        }

        #[test]
        fn the_single_pose_without_fma_matches_too(j in arb_joints(), off in arb_offsets()) {
            // The path a CPU without FMA takes, which `base_from_upper_tip` skips on this one.
            let fast = upper_tip(ChainTrig::new::<false>(&j), &off).to_homogeneous();
            let reference = base_from_upper_tip_product(&j, &off);
            prop_assert!(max_abs_diff(&fast, &reference) < 1e-12, "{fast} vs {reference}");
        }

        #[test]
        fn every_frame_matches_matrix_product(j in arb_joints(), off in arb_offsets()) {
            let fast = all_frames(&j, &off);
            let reference = all_frames_product(&j, &off);
            for (k, (f, r)) in fast.iter().zip(&reference).enumerate() {
                let d = max_abs_diff(&f.to_homogeneous(), r);
                prop_assert!(d < 1e-12, "frame {}: {d}", k + 1);
            }
        }

        #[test]
        fn every_simd_path_matches_the_matrix_product(poses in proptest::collection::vec(arb_joints(), 0..40), off in arb_offsets()) {
            let mut batch = JointBatch::default();
            for p in &poses {
                batch.push(p);
            }
            // Every path this machine runs, each against the reference.
            for path in SimdPath::available() {
                let mut out = PoseBatch::default();
                prop_assert_eq!(base_from_upper_tip_batch_on(path, &batch, &off, &mut out), path);
                prop_assert_eq!(out.translation_m[0].len(), poses.len());
                for (i, p) in poses.iter().enumerate() {
                    let single = base_from_upper_tip_product(p, &off);
                    let got = out.get(i).map(|pose| pose.to_homogeneous());
                    prop_assert!(
                        got.is_some_and(|g| max_abs_diff(&g, &single) < 1e-12),
                        "{} path, pose {i}", path.name()
                    );
                }
            }
        }
    }
}
