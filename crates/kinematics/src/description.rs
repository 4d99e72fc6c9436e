//! The robot description (`assets/robot.toml`): what the file holds and how it is checked.
//!
//! Parsing is serde; validation names the offending field with its TOML path, so that an
//! engineer editing the file sees `cylinders.boom.stroke_m: …` rather than a NaN three layers
//! down. Geometric checks that need the derived models (linkage closure, stroke ranges against
//! joint limits) live in [`crate::Robot::from_description`] and use the same error type.

use serde::{Deserialize, Serialize};

/// A description that cannot be used, and why.
#[derive(Debug, thiserror::Error)]
pub enum DescriptionError {
    #[error("robot description is not valid TOML for this schema: {0}")]
    Parse(String),
    #[error("robot description field `{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

impl DescriptionError {
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// The whole robot description. Units are SI and radians throughout.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    pub name: String,
    pub chain: ChainDescription,
    pub joints: JointsDescription,
    pub gripper: GripperDescription,
    pub linkage: WristLinkageDescription,
    pub cylinders: CylindersDescription,
    #[serde(default)]
    pub ik: IkDescription,
    pub parts: PartsDescription,
    pub hydraulics: HydraulicsDescription,
    pub masses: MassesDescription,
    pub controller: ControllerDescription,
    /// The detailed machine of `robot-sim --plant detailed` (never the predictor's model).
    #[serde(default)]
    pub detailed_plant: DetailedPlantDescription,
    /// The machine's CANopen bus, where its onboard controller drives valves and reads sensors.
    #[serde(default)]
    pub bus: BusDescription,
}

/// The machine's CANopen bus (`docs/wiring.md`): the onboard controller is its NMT master and
/// SYNC producer; each cylinder has a CiA 408 valve drive and a CiA 406 linear encoder, the
/// swing a CiA 408 drive for its motor's valve and a CiA 406 rotary encoder.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BusDescription {
    pub bitrate: u32,
    /// The master's own node id, for its heartbeat.
    pub master_node: u8,
    /// SYNC period: drives take their setpoints and sensors send their values on each.
    pub sync_period_ms: u16,
    /// Every node's heartbeat period; one silent for 1.5 periods stops the machine.
    pub heartbeat_ms: u16,
    /// The master's own heartbeat period.
    pub master_heartbeat_ms: u16,
    /// The consumer time each drive watches the master's heartbeat with (its 0x1016:1): a
    /// drive that hears nothing of the master for this long goes to its fault state on its
    /// own. Two to three master heartbeat periods (CiA 301 leaves the margin to the designer).
    pub master_consumer_ms: u16,
    /// Valve drives of the boom, arm, wrist and gripper cylinders.
    pub valve_nodes: [u8; 4],
    /// The swing motor's valve drive.
    pub swing_valve_node: u8,
    /// Linear encoders of the boom, arm, wrist and gripper strokes.
    pub stroke_encoder_nodes: [u8; 4],
    pub swing_encoder_node: u8,
    /// A linear encoder's position step (its 0x6005:1 measuring step), in metres per count.
    pub stroke_step_m: f64,
    /// A linear encoder's speed unit (0x6030:1), in metres per second per count.
    pub stroke_speed_step_m_s: f64,
    /// The rotary encoder's counts per revolution (its 0x6001).
    pub swing_counts_per_rev: u32,
    /// The rotary encoder's speed unit (0x6030:1), in radians per second per count.
    pub swing_speed_step_rad_s: f64,
    /// A valve drive's pressure transducers' unit (0x6210:1, 0x6211:1), in pascals per count.
    pub pressure_step_pa: f64,
    /// How the boom, arm and wrist angles are measured: a linear encoder on each cylinder, or
    /// (a retrofit machine) an inclinometer on each link and one on the chassis.
    pub joint_sensors: JointSensors,
    /// CiA 410 inclinometers on the boom, the arm, the gripper body and the chassis.
    pub inclinometer_nodes: [u8; 4],
    /// Their slopes' unit (CiA 410's resolution, 0x6000), in degrees per count.
    pub inclinometer_step_deg: f64,
    /// The simulated inclinometers' noise (standard deviation), in degrees.
    pub inclinometer_noise_deg: f64,
    /// What the valve drives' identity (0x1018) must show, checked at boot where given.
    pub valve_identity: NodeIdentity,
    pub linear_encoder_identity: NodeIdentity,
    pub rotary_encoder_identity: NodeIdentity,
}

/// How the boom, arm and wrist angles are measured.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum JointSensors {
    /// A CiA 406 linear encoder on each cylinder.
    #[default]
    Encoders,
    /// A CiA 410 inclinometer on the boom, the arm and the gripper body, one on the chassis;
    /// the gripper cylinder keeps its encoder.
    Inclinometers,
}

/// A device's vendor id and product code (its 0x1018:1 and :2, from its data sheet or EDS);
/// each unset accepts any device of the right profile.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(deny_unknown_fields, default)]
pub struct NodeIdentity {
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
}

impl Default for BusDescription {
    fn default() -> Self {
        Self {
            bitrate: 500_000,
            master_node: 1,
            sync_period_ms: 10,
            heartbeat_ms: 50,
            master_heartbeat_ms: 50,
            master_consumer_ms: 150,
            valve_nodes: [0x10, 0x11, 0x12, 0x13],
            swing_valve_node: 0x14,
            stroke_encoder_nodes: [0x20, 0x21, 0x22, 0x23],
            swing_encoder_node: 0x24,
            stroke_step_m: 1.0e-5,
            stroke_speed_step_m_s: 1.0e-4,
            swing_counts_per_rev: 1 << 20,
            swing_speed_step_rad_s: 1.0e-3,
            pressure_step_pa: 1.0e4,
            joint_sensors: JointSensors::Encoders,
            inclinometer_nodes: [0x28, 0x29, 0x2a, 0x2b],
            inclinometer_step_deg: 0.01,
            inclinometer_noise_deg: 0.01,
            valve_identity: NodeIdentity::default(),
            linear_encoder_identity: NodeIdentity::default(),
            rotary_encoder_identity: NodeIdentity::default(),
        }
    }
}

impl BusDescription {
    /// What node `node` is, in words ("boom valve", "swing encoder", "chassis inclinometer"),
    /// if the bus has it.
    pub fn describe(&self, node: u8) -> Option<String> {
        const PARTS: [&str; 5] = ["boom", "arm", "wrist", "gripper", "swing"];
        const TILTED: [&str; 4] = ["boom", "arm", "wrist", "chassis"];
        let valves = self.valve_nodes.iter().chain([&self.swing_valve_node]);
        if let Some(k) = valves.into_iter().position(|n| *n == node) {
            return Some(format!("{} valve", PARTS[k]));
        }
        let encoders = self
            .stroke_encoder_nodes
            .iter()
            .chain([&self.swing_encoder_node]);
        if let Some(k) = encoders.into_iter().position(|n| *n == node) {
            // With inclinometers the boom's, arm's and wrist's encoders are not on the bus.
            return self
                .nodes()
                .contains(&node)
                .then(|| format!("{} encoder", PARTS[k]));
        }
        let k = self.inclinometer_nodes.iter().position(|n| *n == node)?;
        (self.joint_sensors == JointSensors::Inclinometers)
            .then(|| format!("{} inclinometer", TILTED[k]))
    }

    /// Every node on the bus: the valve drives, then the encoders (with inclinometers, only
    /// the gripper's and the swing's), then the inclinometers.
    pub fn nodes(&self) -> Vec<u8> {
        let mut out: Vec<u8> = self.valve_nodes.to_vec();
        out.push(self.swing_valve_node);
        match self.joint_sensors {
            JointSensors::Encoders => out.extend(self.stroke_encoder_nodes),
            JointSensors::Inclinometers => out.push(self.stroke_encoder_nodes[3]),
        }
        out.push(self.swing_encoder_node);
        if self.joint_sensors == JointSensors::Inclinometers {
            out.extend(self.inclinometer_nodes);
        }
        out
    }
}

/// What the detailed simulated machine adds to the nominal model: a shared pump, second-order
/// spools with hysteresis, oil and hose compliance, seal friction with stiction, a relief
/// valve and a swing whose inertia grows with the payload. The predictor never reads these.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetailedPlantDescription {
    /// The one pump every cylinder and the swing motor draw from.
    pub pump_flow_m3_s: f64,
    /// Oil the swing motor takes at its full speed.
    pub swing_flow_m3_s: f64,
    pub spool_natural_hz: f64,
    pub spool_damping: f64,
    /// Width of the spool's hysteresis band, as a fraction of its travel.
    pub spool_hysteresis: f64,
    /// The oil column and hoses against each axis's moving mass: its resonance and damping.
    pub hydraulic_natural_hz: f64,
    pub hydraulic_damping: f64,
    /// Each axis's moving mass as the cylinder feels it (boom, arm, wrist, gripper).
    pub reflected_mass_kg: [f64; 4],
    /// Seal friction as the pressure on the cap side that overcomes it.
    pub coulomb_friction_pa: f64,
    pub stiction_pa: f64,
    pub viscous_friction_pa_s_m: f64,
    /// Relief valve setting: no chamber rises above it.
    pub relief_pa: f64,
    /// Swing inertia without payload, and the most torque its motor gives.
    pub swing_inertia_kg_m2: f64,
    pub swing_torque_nm: f64,
}

impl Default for DetailedPlantDescription {
    fn default() -> Self {
        Self {
            pump_flow_m3_s: 4.5e-4,
            swing_flow_m3_s: 1.5e-4,
            spool_natural_hz: 9.0,
            spool_damping: 0.8,
            spool_hysteresis: 0.02,
            hydraulic_natural_hz: 15.0,
            hydraulic_damping: 0.3,
            reflected_mass_kg: [2000.0, 800.0, 150.0, 20.0],
            coulomb_friction_pa: 1.0e5,
            stiction_pa: 1.5e5,
            viscous_friction_pa_s_m: 5.0e6,
            relief_pa: 9.0e6,
            swing_inertia_kg_m2: 20.0,
            swing_torque_nm: 300.0,
        }
    }
}

/// The power unit and the swing drive's servo (the cylinders' valves are with each cylinder).
#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HydraulicsDescription {
    pub supply_pa: f64,
    pub return_pa: f64,
    /// The swing motor's valve time constant.
    pub swing_lag_s: f64,
    /// The swing servo's gain: valve fraction per radian of swing error.
    pub swing_servo_gain_per_rad: f64,
}

/// Lumped masses at the links' centres: the gravity loads the cylinders carry, and the URDF's
/// `<inertial>` (each link a solid of its part's size).
#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MassesDescription {
    pub base_kg: f64,
    pub swing_kg: f64,
    pub boom_kg: f64,
    pub arm_kg: f64,
    /// Fixed plate, fingers and wrist linkage together.
    pub gripper_kg: f64,
    pub brick_kg: f64,
}

/// The machine's own controller: its command watchdog and its sensors.
#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerDescription {
    /// No valid command for this long: the valves close and the machine holds.
    pub watchdog_s: f64,
    /// Sensor noise (standard deviation) and resolution of each measured quantity.
    pub stroke_noise_m: f64,
    pub stroke_resolution_m: f64,
    pub speed_noise_m_s: f64,
    pub speed_resolution_m_s: f64,
    pub pressure_noise_pa: f64,
    pub pressure_resolution_pa: f64,
    pub swing_noise_rad: f64,
    pub swing_resolution_rad: f64,
    pub swing_rate_noise_rad_s: f64,
    pub swing_rate_resolution_rad_s: f64,
}

/// Sizes of the solids the part meshes are built from (the chain and pins fix the rest).
/// `_section_m` pairs are (height in the plane of motion, width across it).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PartsDescription {
    /// Base box (x, y, z); the slewing ring rises from its top to the swing bearing.
    pub base_size_m: [f64; 3],
    pub slew_ring_radius_m: f64,
    /// Turntable plate (x, y, z) on top of the slewing ring.
    pub turntable_size_m: [f64; 3],
    /// Counterweight and cab block behind the swing axis (x, y, z).
    pub cab_size_m: [f64; 3],
    pub boom_section_m: [f64; 2],
    pub arm_section_m: [f64; 2],
    /// Radius of the boss around every pin.
    pub boss_radius_m: f64,
    /// Thickness of lugs, cheek plates, knighthead and gripper-rod plates.
    pub plate_thickness_m: f64,
    pub finger_section_m: [f64; 2],
    /// Fingertip pad: length along the finger and how far it stands out towards the other one.
    pub pad_length_m: f64,
    pub pad_height_m: f64,
    pub gear_teeth: u32,
    /// The standard brick (length, height, width).
    pub brick_size_m: [f64; 3],
    /// Work surface extents (x, z) and thickness; its top is the floor, y = 0.
    pub surface_size_m: [f64; 2],
    pub surface_thickness_m: f64,
}

/// The joint-point offsets (X_i, Y_i, Z_i) of A1..A5, each in the previous frame.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ChainDescription {
    pub a1_m: [f64; 3],
    pub a2_m: [f64; 3],
    pub a3_m: [f64; 3],
    pub a4_m: [f64; 3],
    pub a5_m: [f64; 3],
    /// θ5, the fingertip frame's attitude; it has no actuator, so it is a constant of the tool.
    #[serde(default)]
    pub tip_attitude_rad: f64,
}

/// A joint's working range and speed.
#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JointRange {
    pub lower_rad: f64,
    pub upper_rad: f64,
    /// Only the swing drive states one; the cylinder joints' speeds follow from the cylinders.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_speed_rad_s: Option<f64>,
}

/// The machine's configured working ranges. Ranges of cylinder-driven joints must lie inside
/// what the cylinder strokes allow.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JointsDescription {
    pub swing: JointRange,
    pub boom: JointRange,
    pub arm: JointRange,
    pub wrist: JointRange,
    pub opening: JointRange,
    /// The parked pose (swing, boom, arm, wrist, opening): where the simulated machine starts.
    pub home_rad: [f64; 5],
}

/// The geared gripper: the lower finger turns `gear_ratio` times the upper one, the other way.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GripperDescription {
    pub gear_ratio: f64,
    /// Distance between the two finger hinges (the gears' centre distance), on the fixed plate.
    pub gear_center_distance_m: f64,
    /// Opening used where a caller gives none (FK from five chain angles, IK without opening).
    pub default_opening_rad: f64,
}

/// The wrist's closed loop: arm — knighthead — gripper rods — fixed plate, driven at the knuckle.
/// Points are (x, y) in the plane of motion: `arm_` points in the arm frame (frame 3), `plate_`
/// points in the fixed-plate frame (origin at the wrist pin).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WristLinkageDescription {
    pub knighthead_pivot_arm_m: [f64; 2],
    pub knighthead_length_m: f64,
    pub rod_length_m: f64,
    pub rod_pin_plate_m: [f64; 2],
    /// Assembly mode: +1 when the knuckle lies left of the line from the knighthead pivot to the
    /// plate pin (counter-clockwise in the arm frame's x–y plane), −1 when right.
    pub knuckle_side: i8,
}

/// One servo hydraulic cylinder.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderDescription {
    /// Barrel (cap-end) pin in the parent link's frame, (x, y) in the plane of motion.
    pub barrel_pin_m: [f64; 2],
    /// Rod-end pin in the child link's frame; absent for the wrist cylinder, whose rod end is
    /// the linkage's knuckle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rod_pin_m: Option<[f64; 2]>,
    /// Pin-to-pin length fully retracted.
    pub retracted_length_m: f64,
    pub stroke_m: f64,
    pub max_speed_m_s: f64,
    pub bore_m: f64,
    pub rod_diameter_m: f64,
    /// The servo valve: spool time constant, dead band (fraction of full travel), the local
    /// servo gain (spool fraction per metre of stroke error) and the length of each end cushion.
    pub valve_lag_s: f64,
    pub dead_band: f64,
    pub servo_gain_per_m: f64,
    pub cushion_m: f64,
}

/// The four cylinders: boom (swing → boom), arm (boom → arm), wrist (arm → knuckle), gripper
/// (fixed plate → upper finger).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CylindersDescription {
    pub boom: CylinderDescription,
    pub arm: CylinderDescription,
    pub wrist: CylinderDescription,
    pub gripper: CylinderDescription,
}

/// Choices the inverse kinematics makes when the caller leaves them open.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IkDescription {
    /// Gripper pitch (approach angle above horizontal) tried first when none is given.
    pub preferred_pitch_rad: f64,
}

impl Default for IkDescription {
    fn default() -> Self {
        Self {
            preferred_pitch_rad: -core::f64::consts::FRAC_PI_2,
        }
    }
}

impl RobotDescription {
    /// Parses and checks a description; geometric checks follow in `Robot::from_description`.
    pub fn from_toml_str(text: &str) -> Result<Self, DescriptionError> {
        let description: Self =
            toml::from_str(text).map_err(|e| DescriptionError::Parse(toml_error_line(text, &e)))?;
        description.validate()?;
        Ok(description)
    }

    /// Field-level checks: every number finite, lengths positive, ranges ordered.
    pub fn validate(&self) -> Result<(), DescriptionError> {
        self.validate_chain()?;
        self.validate_joints()?;
        self.validate_gripper()?;
        self.validate_linkage()?;
        self.validate_cylinders()?;
        finite("ik.preferred_pitch_rad", self.ik.preferred_pitch_rad)?;
        self.validate_machine()?;
        self.validate_detailed_plant()?;
        self.validate_bus()?;
        self.validate_parts()
    }

    /// The D-H offsets: finite.
    fn validate_chain(&self) -> Result<(), DescriptionError> {
        let c = &self.chain;
        for (name, v) in [
            ("a1_m", c.a1_m),
            ("a2_m", c.a2_m),
            ("a3_m", c.a3_m),
            ("a4_m", c.a4_m),
            ("a5_m", c.a5_m),
        ] {
            finite_all(&format!("chain.{name}"), &v)?;
        }
        finite("chain.tip_attitude_rad", c.tip_attitude_rad)?;
        Ok(())
    }

    /// Each joint's range, speed and home; the swing's drive.
    fn validate_joints(&self) -> Result<(), DescriptionError> {
        let j = &self.joints;
        for (name, r) in [
            ("swing", &j.swing),
            ("boom", &j.boom),
            ("arm", &j.arm),
            ("wrist", &j.wrist),
            ("opening", &j.opening),
        ] {
            let f = format!("joints.{name}");
            finite(&format!("{f}.lower_rad"), r.lower_rad)?;
            finite(&format!("{f}.upper_rad"), r.upper_rad)?;
            if r.lower_rad >= r.upper_rad {
                return Err(DescriptionError::invalid(
                    format!("{f}.upper_rad"),
                    format!("must exceed lower_rad ({})", r.lower_rad),
                ));
            }
            if let Some(speed) = r.max_speed_rad_s {
                positive(&format!("{f}.max_speed_rad_s"), speed)?;
            }
        }
        let ranges = [&j.swing, &j.boom, &j.arm, &j.wrist, &j.opening];
        for (k, (v, r)) in j.home_rad.iter().zip(ranges).enumerate() {
            if !(r.lower_rad..=r.upper_rad).contains(v) {
                return Err(DescriptionError::invalid(
                    "joints.home_rad",
                    format!(
                        "entry {k} = {v} is outside its joint range [{}, {}]",
                        r.lower_rad, r.upper_rad
                    ),
                ));
            }
        }
        if j.swing.max_speed_rad_s.is_none() {
            return Err(DescriptionError::invalid(
                "joints.swing.max_speed_rad_s",
                "the swing drive needs a maximum speed",
            ));
        }
        if j.swing.upper_rad - j.swing.lower_rad > 2.0 * core::f64::consts::PI {
            return Err(DescriptionError::invalid(
                "joints.swing.upper_rad",
                "swing range wider than one turn",
            ));
        }
        Ok(())
    }

    /// The gears and the default opening, within the opening's range.
    fn validate_gripper(&self) -> Result<(), DescriptionError> {
        let g = &self.gripper;
        positive("gripper.gear_ratio", g.gear_ratio)?;
        positive("gripper.gear_center_distance_m", g.gear_center_distance_m)?;
        finite("gripper.default_opening_rad", g.default_opening_rad)?;
        let o = &self.joints.opening;
        if !(o.lower_rad..=o.upper_rad).contains(&g.default_opening_rad) {
            return Err(DescriptionError::invalid(
                "gripper.default_opening_rad",
                format!("outside joints.opening [{}, {}]", o.lower_rad, o.upper_rad),
            ));
        }
        Ok(())
    }

    /// The wrist linkage's pins and lengths.
    fn validate_linkage(&self) -> Result<(), DescriptionError> {
        let l = &self.linkage;
        finite_all("linkage.knighthead_pivot_arm_m", &l.knighthead_pivot_arm_m)?;
        finite_all("linkage.rod_pin_plate_m", &l.rod_pin_plate_m)?;
        positive("linkage.knighthead_length_m", l.knighthead_length_m)?;
        positive("linkage.rod_length_m", l.rod_length_m)?;
        if l.knuckle_side != 1 && l.knuckle_side != -1 {
            return Err(DescriptionError::invalid(
                "linkage.knuckle_side",
                "must be +1 or -1",
            ));
        }
        Ok(())
    }

    /// Each cylinder's pins, sizes and servo: a stroke that fits its barrel, a rod inside its bore.
    fn validate_cylinders(&self) -> Result<(), DescriptionError> {
        let cy = &self.cylinders;
        for (name, cyl, has_rod_pin) in [
            ("boom", &cy.boom, true),
            ("arm", &cy.arm, true),
            ("wrist", &cy.wrist, false),
            ("gripper", &cy.gripper, true),
        ] {
            let f = format!("cylinders.{name}");
            finite_all(&format!("{f}.barrel_pin_m"), &cyl.barrel_pin_m)?;
            match (cyl.rod_pin_m, has_rod_pin) {
                (Some(p), true) => finite_all(&format!("{f}.rod_pin_m"), &p)?,
                (None, true) => {
                    return Err(DescriptionError::invalid(
                        format!("{f}.rod_pin_m"),
                        "missing: the rod-end pin in the child link's frame",
                    ));
                }
                (Some(_), false) => {
                    return Err(DescriptionError::invalid(
                        format!("{f}.rod_pin_m"),
                        "must be absent: the wrist cylinder's rod end is the linkage knuckle",
                    ));
                }
                (None, false) => {}
            }
            positive(&format!("{f}.retracted_length_m"), cyl.retracted_length_m)?;
            positive(&format!("{f}.stroke_m"), cyl.stroke_m)?;
            positive(&format!("{f}.max_speed_m_s"), cyl.max_speed_m_s)?;
            positive(&format!("{f}.bore_m"), cyl.bore_m)?;
            positive(&format!("{f}.rod_diameter_m"), cyl.rod_diameter_m)?;
            positive(&format!("{f}.valve_lag_s"), cyl.valve_lag_s)?;
            positive(&format!("{f}.servo_gain_per_m"), cyl.servo_gain_per_m)?;
            positive(&format!("{f}.cushion_m"), cyl.cushion_m)?;
            if !(0.0..0.5).contains(&cyl.dead_band) {
                return Err(DescriptionError::invalid(
                    format!("{f}.dead_band"),
                    "must be within [0, 0.5)",
                ));
            }
            if cyl.stroke_m >= cyl.retracted_length_m {
                return Err(DescriptionError::invalid(
                    format!("{f}.stroke_m"),
                    format!(
                        "a stroke of {} m does not fit in a barrel {} m long pin to pin",
                        cyl.stroke_m, cyl.retracted_length_m
                    ),
                ));
            }
            if cyl.rod_diameter_m >= cyl.bore_m {
                return Err(DescriptionError::invalid(
                    format!("{f}.rod_diameter_m"),
                    "must be smaller than the bore",
                ));
            }
        }
        Ok(())
    }

    /// The parts' sizes, for the meshes: positive.
    fn validate_parts(&self) -> Result<(), DescriptionError> {
        let p = &self.parts;
        for (name, v) in [
            ("base_size_m", &p.base_size_m[..]),
            ("turntable_size_m", &p.turntable_size_m[..]),
            ("cab_size_m", &p.cab_size_m[..]),
            ("boom_section_m", &p.boom_section_m[..]),
            ("arm_section_m", &p.arm_section_m[..]),
            ("finger_section_m", &p.finger_section_m[..]),
            ("brick_size_m", &p.brick_size_m[..]),
            ("surface_size_m", &p.surface_size_m[..]),
        ] {
            for x in v {
                positive(&format!("parts.{name}"), *x)?;
            }
        }
        for (name, v) in [
            ("slew_ring_radius_m", p.slew_ring_radius_m),
            ("boss_radius_m", p.boss_radius_m),
            ("plate_thickness_m", p.plate_thickness_m),
            ("pad_length_m", p.pad_length_m),
            ("pad_height_m", p.pad_height_m),
            ("surface_thickness_m", p.surface_thickness_m),
        ] {
            positive(&format!("parts.{name}"), v)?;
        }
        if p.gear_teeth < 6 {
            return Err(DescriptionError::invalid(
                "parts.gear_teeth",
                "at least 6 teeth",
            ));
        }
        Ok(())
    }
}

impl RobotDescription {
    /// The bus: node ids in 1..=127, each once and none the master's; periods that let a
    /// heartbeat be told from silence; scales that are positive.
    fn validate_bus(&self) -> Result<(), DescriptionError> {
        let b = &self.bus;
        let nodes = b.nodes();
        for (k, n) in nodes.iter().chain([&b.master_node]).enumerate() {
            if !(1..=127).contains(n) {
                return Err(DescriptionError::invalid(
                    "bus",
                    format!("node id {n} is outside 1..=127"),
                ));
            }
            if nodes[..k.min(nodes.len())].contains(n) {
                return Err(DescriptionError::invalid(
                    "bus",
                    format!("node id {n} is used twice"),
                ));
            }
        }
        if !(10_000..=1_000_000).contains(&b.bitrate) {
            return Err(DescriptionError::invalid(
                "bus.bitrate",
                format!("{} is outside CiA 301's 10 kbit/s..1 Mbit/s", b.bitrate),
            ));
        }
        for (name, ms) in [
            ("sync_period_ms", b.sync_period_ms),
            ("heartbeat_ms", b.heartbeat_ms),
            ("master_heartbeat_ms", b.master_heartbeat_ms),
        ] {
            if ms == 0 {
                return Err(DescriptionError::invalid(
                    format!("bus.{name}"),
                    "must be at least 1 ms",
                ));
            }
        }
        let beat = u32::from(b.master_heartbeat_ms);
        if !(2 * beat..=3 * beat).contains(&u32::from(b.master_consumer_ms)) {
            return Err(DescriptionError::invalid(
                "bus.master_consumer_ms",
                format!(
                    "{} ms is not two to three master heartbeats ({}..={} ms): shorter trips the \
                     drives on one late heartbeat, longer leaves them on a dead master's setpoint",
                    b.master_consumer_ms,
                    2 * beat,
                    3 * beat
                ),
            ));
        }
        for (name, v) in [
            ("stroke_step_m", b.stroke_step_m),
            ("stroke_speed_step_m_s", b.stroke_speed_step_m_s),
            ("swing_speed_step_rad_s", b.swing_speed_step_rad_s),
            ("pressure_step_pa", b.pressure_step_pa),
            ("inclinometer_step_deg", b.inclinometer_step_deg),
            ("swing_counts_per_rev", f64::from(b.swing_counts_per_rev)),
        ] {
            positive(&format!("bus.{name}"), v)?;
        }
        Ok(())
    }

    /// The detailed plant: every number positive, dampings and the hysteresis band sensible,
    /// the relief valve above the return line.
    fn validate_detailed_plant(&self) -> Result<(), DescriptionError> {
        let p = &self.detailed_plant;
        let f = |n: &str| format!("detailed_plant.{n}");
        for (name, v) in [
            ("pump_flow_m3_s", p.pump_flow_m3_s),
            ("swing_flow_m3_s", p.swing_flow_m3_s),
            ("spool_natural_hz", p.spool_natural_hz),
            ("spool_damping", p.spool_damping),
            ("hydraulic_natural_hz", p.hydraulic_natural_hz),
            ("hydraulic_damping", p.hydraulic_damping),
            ("relief_pa", p.relief_pa),
            ("swing_inertia_kg_m2", p.swing_inertia_kg_m2),
            ("swing_torque_nm", p.swing_torque_nm),
        ] {
            positive(&f(name), v)?;
        }
        for (k, m) in p.reflected_mass_kg.iter().enumerate() {
            positive(&format!("{}[{k}]", f("reflected_mass_kg")), *m)?;
        }
        for (name, v) in [
            ("coulomb_friction_pa", p.coulomb_friction_pa),
            ("stiction_pa", p.stiction_pa),
            ("viscous_friction_pa_s_m", p.viscous_friction_pa_s_m),
            ("spool_hysteresis", p.spool_hysteresis),
        ] {
            finite(&f(name), v)?;
            if v < 0.0 {
                return Err(DescriptionError::invalid(f(name), "must not be negative"));
            }
        }
        if p.spool_hysteresis >= 0.5 {
            return Err(DescriptionError::invalid(
                f("spool_hysteresis"),
                "must be below 0.5 of the spool's travel",
            ));
        }
        if p.relief_pa <= self.hydraulics.return_pa {
            return Err(DescriptionError::invalid(
                f("relief_pa"),
                "must exceed hydraulics.return_pa",
            ));
        }
        Ok(())
    }

    /// The power unit, masses and controller: every number positive, return below supply, and
    /// the swing drive's speed stated.
    fn validate_machine(&self) -> Result<(), DescriptionError> {
        let h = &self.hydraulics;
        let m = &self.masses;
        let c = &self.controller;
        for (name, v) in [
            ("hydraulics.supply_pa", h.supply_pa),
            ("hydraulics.return_pa", h.return_pa),
            ("hydraulics.swing_lag_s", h.swing_lag_s),
            (
                "hydraulics.swing_servo_gain_per_rad",
                h.swing_servo_gain_per_rad,
            ),
            ("masses.base_kg", m.base_kg),
            ("masses.swing_kg", m.swing_kg),
            ("masses.boom_kg", m.boom_kg),
            ("masses.arm_kg", m.arm_kg),
            ("masses.gripper_kg", m.gripper_kg),
            ("masses.brick_kg", m.brick_kg),
            ("controller.watchdog_s", c.watchdog_s),
            ("controller.stroke_resolution_m", c.stroke_resolution_m),
            ("controller.speed_resolution_m_s", c.speed_resolution_m_s),
            (
                "controller.pressure_resolution_pa",
                c.pressure_resolution_pa,
            ),
            ("controller.swing_resolution_rad", c.swing_resolution_rad),
            (
                "controller.swing_rate_resolution_rad_s",
                c.swing_rate_resolution_rad_s,
            ),
        ] {
            positive(name, v)?;
        }
        for (name, v) in [
            ("controller.stroke_noise_m", c.stroke_noise_m),
            ("controller.speed_noise_m_s", c.speed_noise_m_s),
            ("controller.pressure_noise_pa", c.pressure_noise_pa),
            ("controller.swing_noise_rad", c.swing_noise_rad),
            (
                "controller.swing_rate_noise_rad_s",
                c.swing_rate_noise_rad_s,
            ),
        ] {
            finite(name, v)?;
            if v < 0.0 {
                return Err(DescriptionError::invalid(name, "must not be negative"));
            }
        }
        if h.return_pa >= h.supply_pa {
            return Err(DescriptionError::invalid(
                "hydraulics.return_pa",
                format!("must be below the supply pressure ({} Pa)", h.supply_pa),
            ));
        }
        if self.joints.swing.max_speed_rad_s.is_none() {
            return Err(DescriptionError::invalid(
                "joints.swing.max_speed_rad_s",
                "missing: the swing drive's top speed",
            ));
        }
        Ok(())
    }

    /// The swing drive's top speed (validated present).
    pub fn swing_max_speed_rad_s(&self) -> f64 {
        self.joints.swing.max_speed_rad_s.unwrap_or(f64::NAN)
    }
}

/// A TOML error as one line: `line L, column C: message`.
pub fn toml_error_line(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            match key_at(text, line) {
                Some(key) => format!("line {line}, column {column} ({key}): {message}"),
                None => format!("line {line}, column {column}: {message}"),
            }
        }
        None => message,
    }
}

/// The dotted key set on line `line` (1-based) of a TOML text, with its table: what an error
/// there is about, named as the documentation names it.
fn key_at(text: &str, line: usize) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    let (key, _) = lines.get(line.checked_sub(1)?)?.split_once('=')?;
    let key = key.trim();
    let table = lines[..line - 1]
        .iter()
        .rev()
        .map(|l| l.trim())
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim());
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_owned(),
    })
}

fn finite(field: &str, v: f64) -> Result<(), DescriptionError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(DescriptionError::invalid(
            field,
            format!("must be a finite number, got {v}"),
        ))
    }
}

fn finite_all(field: &str, v: &[f64]) -> Result<(), DescriptionError> {
    v.iter().try_for_each(|x| finite(field, *x))
}

fn positive(field: &str, v: f64) -> Result<(), DescriptionError> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(DescriptionError::invalid(
            field,
            format!("must be positive, got {v}"),
        ))
    }
}
