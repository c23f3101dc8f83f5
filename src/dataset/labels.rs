//! Labels: the paper's extraction angle θ and its mapping to the training target.
//!
//! θ is measured in a top view with θ = 90° = the heading and θ growing **clockwise** (θ = 60° looks
//! 30° left of the heading, so the heading lies 30° right of the view centre). In the yaw convention of
//! [`crate::pano`] (+ = right), `yaw = θ - 90°`. Front views: θ ∈ [30°, 150°], label `t = θ`.
//! Back views (drone sources): θ ∈ [210°, 330°], mapped onto the front range by a [`BackMapping`].
//! Normalised target `y = (t - 90°)/60°` ∈ [-1, 1] (the paper's `2(t - 30°)/120° - 1`).
//! `y < 0` (t < 90°) means the way out lies right of the view centre: turn clockwise.

use std::str::FromStr;

/// Front sampling range of θ in degrees (the paper).
pub const FRONT_RANGE: (f64, f64) = (30.0, 150.0);
/// Back sampling range of θ in degrees (the paper, drone sources only).
pub const BACK_RANGE: (f64, f64) = (210.0, 330.0);

/// How a back view (θ ∈ [210°, 330°]) is relabelled onto the front range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackMapping {
    /// `t = θ - 180°`: "back" (θ = 270°) is a second heading; geometrically consistent (default).
    #[default]
    Rotate,
    /// `t = 360° - θ` with the view flipped horizontally: also consistent.
    Mirror,
    /// `t = 360° - θ` without a flip, as the paper writes it: the label is the mirror image of the
    /// truth (θ = 240° has "back" 30° to the right, but gets t = 120°, "30° to the left").
    Paper,
}

impl BackMapping {
    pub const ALL: [BackMapping; 3] =
        [BackMapping::Rotate, BackMapping::Mirror, BackMapping::Paper];

    pub fn as_str(self) -> &'static str {
        match self {
            BackMapping::Rotate => "rotate",
            BackMapping::Mirror => "mirror",
            BackMapping::Paper => "paper",
        }
    }
}

impl std::fmt::Display for BackMapping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for BackMapping {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "rotate" => Ok(Self::Rotate),
            "mirror" => Ok(Self::Mirror),
            "paper" => Ok(Self::Paper),
            other => Err(format!(
                "unknown back mapping {other:?} (rotate, mirror, paper)"
            )),
        }
    }
}

/// The label of one view.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Label {
    /// Extraction angle θ in degrees, [0, 360).
    pub theta_deg: f64,
    /// Label t in degrees, [30, 150].
    pub label_deg: f64,
    /// Normalised target y = (t - 90)/60.
    pub y: f64,
    /// The view must be flipped horizontally for the label to hold (mirror mapping of a back view).
    pub flip: bool,
    /// Extracted from the back range.
    pub back: bool,
}

/// `y = (t - 90°)/60°`.
pub fn normalise(label_deg: f64) -> f64 {
    (label_deg - 90.0) / 60.0
}

/// `t = 90° + 60°·y`.
pub fn denormalise(y: f64) -> f64 {
    90.0 + 60.0 * y
}

/// `yaw = θ - 90°`, wrapped to (-180°, 180°].
pub fn theta_to_yaw(theta_deg: f64) -> f64 {
    let y = (theta_deg - 90.0).rem_euclid(360.0);
    if y > 180.0 {
        y - 360.0
    } else {
        y
    }
}

/// `θ = 90° + yaw`, wrapped to [0°, 360°).
pub fn yaw_to_theta(yaw_deg: f64) -> f64 {
    (90.0 + yaw_deg).rem_euclid(360.0)
}

/// Label of a front view (θ used as is).
pub fn front_label(theta_deg: f64) -> Label {
    Label {
        theta_deg,
        label_deg: theta_deg,
        y: normalise(theta_deg),
        flip: false,
        back: false,
    }
}

/// Label of a back view under `mapping`.
pub fn back_label(theta_deg: f64, mapping: BackMapping) -> Label {
    let (t, flip) = match mapping {
        BackMapping::Rotate => (theta_deg - 180.0, false),
        BackMapping::Mirror => (360.0 - theta_deg, true),
        BackMapping::Paper => (360.0 - theta_deg, false),
    };
    Label {
        theta_deg,
        label_deg: t,
        y: normalise(t),
        flip,
        back: true,
    }
}

/// The label of a view at θ, if θ lies in the front or back range (inclusive); `None` otherwise.
pub fn label_for_theta(theta_deg: f64, mapping: BackMapping) -> Option<Label> {
    let th = theta_deg.rem_euclid(360.0);
    let eps = 1e-9;
    if th >= FRONT_RANGE.0 - eps && th <= FRONT_RANGE.1 + eps {
        Some(front_label(th))
    } else if th >= BACK_RANGE.0 - eps && th <= BACK_RANGE.1 + eps {
        Some(back_label(th, mapping))
    } else {
        None
    }
}

/// Signed angle (degrees, + = right of the view centre) at which the relevant heading (the front
/// heading for front views, "back" for back views) appears in the view as it is finally presented
/// (after the flip, if any). This is the geometric truth the label must encode: `90° - t`.
pub fn true_heading_offset_deg(label: &Label) -> f64 {
    let to_heading = if label.back {
        270.0 - label.theta_deg
    } else {
        90.0 - label.theta_deg
    };
    if label.flip {
        -to_heading
    } else {
        to_heading
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn paper_examples() {
        assert_eq!(front_label(60.0).y, -0.5);
        assert_eq!(back_label(210.0, BackMapping::Paper).label_deg, 150.0);
        assert_eq!(back_label(240.0, BackMapping::Rotate).label_deg, 60.0);
        assert_eq!(back_label(240.0, BackMapping::Mirror).label_deg, 120.0);
        assert!(label_for_theta(180.0, BackMapping::Rotate).is_none());
        assert_eq!(theta_to_yaw(270.0), 180.0);
        assert_eq!(yaw_to_theta(-30.0), 60.0);
        assert_eq!("Mirror".parse::<BackMapping>(), Ok(BackMapping::Mirror));
        assert!("x".parse::<BackMapping>().is_err());
    }

    proptest! {
        #[test]
        fn consistent_mappings_encode_the_geometry(theta in 210.0f64..330.0) {
            for m in [BackMapping::Rotate, BackMapping::Mirror] {
                let l = back_label(theta, m);
                prop_assert!((true_heading_offset_deg(&l) - (90.0 - l.label_deg)).abs() < 1e-9);
                prop_assert!(l.y >= -1.0 && l.y <= 1.0);
            }
            let p = back_label(theta, BackMapping::Paper);
            // The paper's mapping is exactly mirrored.
            prop_assert!((true_heading_offset_deg(&p) + (90.0 - p.label_deg)).abs() < 1e-9);
        }

        #[test]
        fn front_labels_round_trip(theta in 30.0f64..150.0) {
            let l = front_label(theta);
            prop_assert!((denormalise(l.y) - theta).abs() < 1e-9);
            prop_assert!((yaw_to_theta(theta_to_yaw(theta)) - theta).abs() < 1e-9);
        }
    }
}
