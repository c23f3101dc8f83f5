//! The words of the flight: every note, ending, hold reason and landing cause the flight core
//! gives as a value ([`crate::control::vocabulary`]), as the log pane, the flight log and the
//! summary say it.

use super::view::LogLevel;
use crate::control::{Ending, HoldReason, LandCause, Note};

/// Why the drone hovers, in a few words.
pub fn hold(h: HoldReason) -> &'static str {
    match h {
        HoldReason::LinkLost => "link lost",
        HoldReason::NoVideo => "no video",
        HoldReason::StalePrediction => "stale prediction",
    }
}

/// Why the arbiter landed.
pub fn land_cause(c: LandCause) -> &'static str {
    match c {
        LandCause::BatteryLow => "battery below the landing threshold",
        LandCause::MaxFlightTime => "maximum flight time reached",
        LandCause::LinkLost => "link lost for too long",
        LandCause::NoVideo => "no video for too long in Auto",
    }
}

/// What the recording key says: recording is a flag of `fly`, not a key.
pub const RECORDING_IS_A_FLAG: &str = "recording is started with --record DIR";

/// A note's severity and line.
pub fn note(n: &Note) -> (LogLevel, String) {
    use LogLevel::{Error, Info, Warn};
    match n {
        Note::Phase { from, to } => (Info, format!("phase: {from:?} -> {to:?}")),
        Note::MotorsCut | Note::Emergency => (Error, "EMERGENCY: motors cut".into()),
        Note::TakeoffFailed { error } => (Error, format!("takeoff failed: {error}")),
        Note::LandFailed { error } => (Error, format!("land: {error}")),
        Note::LandAgain { attempt } => (
            Warn,
            format!("land again (attempt {attempt}): the drone still reports flying"),
        ),
        Note::EmergencyArmed => (Warn, "press ! again to cut the motors".into()),
        Note::Override => (
            Warn,
            "override: a stick key took control from the network".into(),
        ),
        Note::Refused { request, why } => (Warn, format!("{request:?} refused: {why}")),
        Note::ReportsAirborne => (Info, "the drone reports it is in the air".into()),
        Note::ReportsGrounded => (Warn, "the drone reports it is on the ground".into()),
        Note::TakeoffRetry => (Warn, "takeoff failed: trying again".into()),
        Note::Reconnected { error: None } => {
            (Info, "link lost: `command` and `streamon` answered".into())
        }
        Note::Reconnected { error: Some(e) } => {
            (Info, format!("link lost: reconnect attempt: {e}"))
        }
        Note::SafetyAction { action, cause } => (
            Warn,
            format!("{action:?}: {}", cause.map_or("", land_cause)),
        ),
        Note::LinkLost => (Error, "LINK LOST: hovering".into()),
        Note::LinkBack => (Info, "link back".into()),
        Note::AutoOn => (Info, "Auto on: the network steers yaw".into()),
        Note::AutoResumed => (Info, "Auto resumed".into()),
        Note::Hold { why: Some(w) } => (Warn, format!("hold: {}, hovering", hold(*w))),
        Note::Hold { why: None } => (Warn, "hold: hovering".into()),
        Note::AutoOff => (Info, "Auto off: manual control".into()),
        Note::Landing => (Info, "landing".into()),
    }
}

/// How a flight ended, in the summary's words: what ended it, and the failure (exit 3) when it
/// is one.
pub fn ending(e: Ending) -> (String, Option<String>) {
    let by = match e {
        Ending::Quit => "quit".to_string(),
        Ending::MissionComplete => "mission complete".into(),
        Ending::TakeoffRefused { .. } => "takeoff refused".into(),
        Ending::TakeoffFailed { .. } => "takeoff failed".into(),
        Ending::DroneDown => "drone down during the mission".into(),
        Ending::SafetyLanding { cause } => format!("safety landing: {}", land_cause(cause)),
        Ending::NoAnswer { .. } => "setup failed".into(),
    };
    let failure = e.is_failure().then(|| match e {
        Ending::TakeoffRefused { why } => format!("takeoff refused: {why}"),
        Ending::TakeoffFailed { attempts } => format!("takeoff failed {attempts} times"),
        Ending::DroneDown => "the drone came down during the mission".into(),
        Ending::NoAnswer { attempts } => {
            format!("no answer from the drone ({attempts} x `command`)")
        }
        _ => by.clone(),
    });
    (by, failure)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::flight::mode_note;
    use crate::control::{Mode, Refusal};

    #[test]
    fn mode_changes_read_as_before() {
        let manual = (Mode::Manual, None);
        let auto = (Mode::Auto, None);
        let hold = (Mode::Hold, Some(HoldReason::NoVideo));
        let text = |b, a| mode_note(b, a).map(|n| note(&n).1);
        assert_eq!(
            text(manual, auto).as_deref(),
            Some("Auto on: the network steers yaw")
        );
        assert_eq!(
            text(auto, hold).as_deref(),
            Some("hold: no video, hovering")
        );
        assert_eq!(text(hold, auto).as_deref(), Some("Auto resumed"));
        assert_eq!(
            text(auto, manual).as_deref(),
            Some("Auto off: manual control")
        );
        assert_eq!(
            text(auto, (Mode::Landing, None)).as_deref(),
            Some("landing")
        );
        let (level, t) = note(&Note::Emergency);
        assert_eq!(level, LogLevel::Error);
        assert!(t.contains("EMERGENCY"));
    }

    #[test]
    fn endings_name_their_failure() {
        assert_eq!(ending(Ending::Quit), ("quit".into(), None));
        let (by, failure) = ending(Ending::SafetyLanding {
            cause: LandCause::LinkLost,
        });
        assert_eq!(by, "safety landing: link lost for too long");
        assert_eq!(failure.as_deref(), Some(by.as_str()));
        let (_, failure) = ending(Ending::SafetyLanding {
            cause: LandCause::BatteryLow,
        });
        assert_eq!(failure, None, "a battery landing is a success");
        let (by, failure) = ending(Ending::TakeoffRefused {
            why: Refusal::BatteryLow(5),
        });
        assert_eq!(by, "takeoff refused");
        assert!(failure.is_some_and(|f| f.contains("battery 5 %")));
        let (_, failure) = ending(Ending::TakeoffFailed { attempts: 3 });
        assert!(failure.is_some_and(|f| f.contains("3 times")));
    }
}
