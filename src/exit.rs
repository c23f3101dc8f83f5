//! Exit codes: what a script calling `tello-yaw` can tell apart without reading the message.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | success |
//! | 1 | any other failure |
//! | 2 | bad command line or settings (clap's own code for a bad flag) |
//! | 3 | link or drone failure: no reply, link lost beyond recovery (a safety landing for it), takeoff refused |
//! | 4 | model file invalid (not ONNX, bad sidecar, wrong contract, hash mismatch) |
//! | 5 | data or I/O error (a file that cannot be read or written, a bad recording or dataset) |
//! | 130 | interrupted (Ctrl-C); a flight still ends with the drone commanded to land |
//!
//! Errors are classified by walking their chain of causes for a typed error, never by their text.

/// A bad value on the command line or in the settings (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// The drone did not do what the flight needs (exit 3): refused takeoff, came down, no answer.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DroneError(pub String);

/// Stopped by Ctrl-C (exit 130).
#[derive(Debug, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

/// Bad command line or settings.
pub const USAGE: u8 = 2;
/// Link or drone failure.
pub const LINK: u8 = 3;
/// Model file invalid.
pub const MODEL: u8 = 4;
/// Data or I/O error.
pub const DATA: u8 = 5;
/// Interrupted.
pub const INTERRUPTED: u8 = 130;

/// The exit code for `e`: the first cause in its chain that has a class decides (so a model
/// error wrapped in "cannot start the flight" is still a model error); 1 when none has.
pub fn code(e: &anyhow::Error) -> u8 {
    for cause in e.chain() {
        if let Some(c) = class(cause) {
            return c;
        }
    }
    1
}

fn class(e: &(dyn std::error::Error + 'static)) -> Option<u8> {
    use crate::model::ModelError;
    if e.is::<Interrupted>() {
        return Some(INTERRUPTED);
    }
    if e.is::<UsageError>() || e.is::<crate::settings::SettingsError>() || e.is::<clap::Error>() {
        return Some(USAGE);
    }
    if e.is::<DroneError>() || e.is::<crate::link::LinkError>() {
        return Some(LINK);
    }
    if let Some(m) = e.downcast_ref::<ModelError>() {
        return Some(match m {
            ModelError::Io { .. } => DATA,
            ModelError::BadInput(_) | ModelError::BadArch(_) => USAGE,
            _ => MODEL,
        });
    }
    let data = e.is::<std::io::Error>()
        || e.is::<serde_json::Error>()
        || e.is::<crate::replay::ReplayError>()
        || e.is::<crate::video::record::RecordError>()
        || e.is::<crate::video::decode::DecodeError>()
        || e.is::<crate::closedloop::record::RecordError>()
        || e.is::<crate::flightlog::LogError>()
        || e.is::<crate::flightlog::RerunError>()
        || e.is::<crate::world::WorldError>()
        || e.is::<crate::pano::PanoError>()
        || e.is::<crate::eval::EvalError>()
        || e.is::<crate::plot::PlotError>();
    data.then_some(DATA)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context as _;

    #[test]
    fn the_chain_decides_not_the_text() {
        let usage = anyhow::Error::new(UsageError("--runs must be at least 2".into()));
        assert_eq!(code(&usage), USAGE);
        let link: anyhow::Result<()> = Err(crate::link::LinkError::Timeout("command".into()))
            .context("no answer from the drone");
        assert_eq!(code(&link.unwrap_err()), LINK);
        let model = anyhow::Error::new(crate::model::ModelError::NotOnnx {
            path: "x.onnx".into(),
            reason: "not a protobuf".into(),
        })
        .context("loading the model");
        assert_eq!(code(&model), MODEL);
        let missing = anyhow::Error::new(crate::model::ModelError::Io {
            path: "x.onnx".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        });
        assert_eq!(code(&missing), DATA);
        let io = anyhow::Error::new(std::io::Error::from(std::io::ErrorKind::PermissionDenied))
            .context("writing the recording");
        assert_eq!(code(&io), DATA);
        assert_eq!(code(&anyhow::Error::new(Interrupted)), INTERRUPTED);
        // Text that looks like a class is not one.
        assert_eq!(code(&anyhow::anyhow!("no reply to `command` in time")), 1);
    }
}
