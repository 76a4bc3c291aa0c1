//! The Franka Hand in MuJoCo: a free hand body in the Panda TCP frame (z the approach
//! direction, y the closing direction, origin between the fingertip pads), welded to a mocap
//! target that follows the plan (a mocap body itself has no velocity, so its contacts would
//! carry no friction; the weld gives the hand real motion), gravity compensated as the arm
//! holds it; two fingers on slide joints coupled as the hand's rack couples them, each driven by
//! a position servo whose force saturates at the hand's continuous grip force.
//!
//! Dimensions (Franka Emika, "Franka Hand" product manual and datasheet): 80 mm maximum
//! opening (40 mm travel per finger), 70 N continuous grip force (140 N peak), hand body 204 mm
//! across the jaw, fingertip pads about 18 mm wide and 17 mm long at the tip of 54 mm fingers;
//! the TCP 103.4 mm from the flange. The arm is checked kinematically elsewhere, so the hand
//! floats: a mocap body driven along the plan's waypoints.

use std::fmt::Write as _;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// Maximum opening between the pads (m).
pub const MAX_OPENING: f64 = 0.08;
/// Continuous grip force per finger (N).
pub const GRIP_FORCE: f64 = 70.0;

/// Physical parameters of the hand and its contacts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandParams {
    /// Sliding friction of the pads (MuJoCo uses the pad's, by geom priority, for every pad
    /// contact).
    pub friction: f64,
    /// Force limit of each finger's servo (N).
    pub force: f64,
    /// Servo stiffness (N/m) and damping (N s/m) of each finger.
    pub kp: f64,
    pub kv: f64,
    /// Pad half sizes: x (width), y (thickness), z (length along the approach) (m).
    pub pad_half: [f64; 3],
}

impl Default for HandParams {
    fn default() -> Self {
        Self {
            friction: 0.5,
            force: GRIP_FORCE,
            kp: 4000.0,
            kv: 40.0,
            pad_half: [0.009, 0.003, 0.0085],
        }
    }
}

/// Names the trial refers to.
pub const HAND_BODY: &str = "hand";
pub const HAND_TARGET: &str = "hand_target";
pub const PAD_LEFT: &str = "pad_left";
pub const PAD_RIGHT: &str = "pad_right";
/// The hand's geoms that can touch the scene.
pub const HAND_GEOMS: [&str; 6] = [
    "palm",
    "wrist",
    "finger_left",
    "finger_right",
    PAD_LEFT,
    PAD_RIGHT,
];

/// Servo target that closes the hand: beyond closed, so the force limit is what stops it.
pub const CLOSE_TARGET: f64 = -0.02;

fn pose_attrs(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    format!(
        "pos=\"{:.6} {:.6} {:.6}\" quat=\"{:.8} {:.8} {:.8} {:.8}\"",
        t.x, t.y, t.z, q.w, q.i, q.j, q.k
    )
}

/// The hand as MJCF: the bodies for the worldbody (the mocap target and the welded hand, both
/// at `world_from_tcp`) and the `<equality>` and `<actuator>` sections. The hand adds seven
/// positions (its free joint) and then the two finger joints to the model's `qpos`.
pub fn hand_mjcf(h: &HandParams, world_from_tcp: &Isometry3<f64>) -> (String, String) {
    let [px, py, pz] = h.pad_half;
    let mu = h.friction;
    let pad = |name: &str, side: f64| {
        format!(
            "<geom name=\"{name}\" type=\"box\" size=\"{px:.4} {py:.4} {pz:.4}\" pos=\"0 {:.4} {:.4}\" \
             priority=\"1\" friction=\"{mu:.4} 0.005 0.0001\" condim=\"4\" rgba=\"0.15 0.15 0.15 1\"/>",
            side * py,
            0.008 - pz
        )
    };
    // Finger above the pad: 20 mm wide, 12 mm thick, recessed 1 mm behind the pad's face.
    let finger = |name: &str, side: f64| {
        format!(
            "<geom name=\"{name}\" type=\"box\" size=\"0.0100 0.0060 0.0190\" pos=\"0 {:.4} -0.0280\" \
             rgba=\"0.85 0.85 0.85 1\"/>",
            side * 0.007
        )
    };
    let mut b = String::new();
    let _ = write!(
        b,
        "<body name=\"{HAND_TARGET}\" mocap=\"true\" {0}/>\n\
         <body name=\"{HAND_BODY}\" gravcomp=\"1\" {0}>\n<freejoint name=\"{HAND_BODY}\"/>\n\
         <geom name=\"palm\" type=\"box\" size=\"0.0330 0.1020 0.0287\" pos=\"0 0 -0.0757\" rgba=\"0.9 0.9 0.9 1\"/>\n\
         <geom name=\"wrist\" type=\"cylinder\" size=\"0.0450 0.0250\" pos=\"0 0 -0.1290\" rgba=\"0.9 0.9 0.9 1\"/>\n",
        pose_attrs(world_from_tcp)
    );
    for (name, side, pad_name) in [
        ("finger_left", 1.0, PAD_LEFT),
        ("finger_right", -1.0, PAD_RIGHT),
    ] {
        let _ = write!(
            b,
            "<body name=\"{name}\" gravcomp=\"1\">\n\
             <joint name=\"{name}\" type=\"slide\" axis=\"0 {side:.0} 0\" range=\"0 {:.3}\" armature=\"0.05\" damping=\"5\"/>\n\
             <inertial pos=\"0 {:.3} -0.02\" mass=\"0.05\" diaginertia=\"2e-5 2e-5 1e-5\"/>\n\
             {}\n{}\n</body>\n",
            MAX_OPENING / 2.0,
            side * 0.008,
            finger(name, side),
            pad(pad_name, side),
        );
    }
    b.push_str("</body>\n");
    let mut a = String::new();
    let _ = write!(
        a,
        "<equality><weld body1=\"{HAND_BODY}\" body2=\"{HAND_TARGET}\" solref=\"0.01 1\"/>\
         <joint joint1=\"finger_right\" joint2=\"finger_left\" polycoef=\"0 1 0 0 0\"/></equality>\n<actuator>\n"
    );
    for name in ["finger_left", "finger_right"] {
        let _ = writeln!(
            a,
            "<position name=\"{name}\" joint=\"{name}\" kp=\"{:.1}\" kv=\"{:.1}\" ctrlrange=\"{CLOSE_TARGET:.3} {:.3}\" forcerange=\"{:.1} {:.1}\"/>",
            h.kp,
            h.kv,
            MAX_OPENING / 2.0,
            -h.force,
            h.force
        );
    }
    a.push_str("</actuator>\n");
    (b, a)
}
