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

/// Every message of `e`'s chain, outermost first, joined by ": ". Each of the project's errors
/// says what failed and leaves the cause to `source()`, so each cause appears once.
pub fn causes(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = String::new();
    let mut next = Some(e);
    while let Some(c) = next {
        let s = c.to_string();
        if !s.is_empty() {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&s);
        }
        next = c.source();
    }
    out
}

/// The class of one error of the chain, by its type and variant (a wrapper that only forwards
/// its cause, `#[error(transparent)]`, is classified by what it wraps).
fn class(e: &(dyn std::error::Error + 'static)) -> Option<u8> {
    if e.is::<Interrupted>() {
        return Some(INTERRUPTED);
    }
    if e.is::<UsageError>() || e.is::<crate::settings::SettingsError>() || e.is::<clap::Error>() {
        return Some(USAGE);
    }
    if e.is::<DroneError>() || e.is::<crate::link::LinkError>() {
        return Some(LINK);
    }
    if let Some(m) = e.downcast_ref::<crate::model::ModelError>() {
        return Some(model(m));
    }
    #[cfg(feature = "train")]
    if let Some(t) = e.downcast_ref::<crate::train::TrainError>() {
        return train(t);
    }
    if let Some(d) = e.downcast_ref::<crate::dataset::DatasetError>() {
        return Some(dataset(d));
    }
    if let Some(v) = e.downcast_ref::<crate::eval::EvalError>() {
        return Some(offline_eval(v));
    }
    if let Some(v) = e.downcast_ref::<crate::closedloop::eval::EvalError>() {
        return Some(closed_loop(v));
    }
    if let Some(w) = e.downcast_ref::<crate::world::WorldError>() {
        return Some(world(w));
    }
    if let Some(r) = e.downcast_ref::<crate::replay::ReplayError>() {
        return Some(match r {
            crate::replay::ReplayError::Model(m) => model(m),
            _ => DATA,
        });
    }
    if let Some(r) = e.downcast_ref::<crate::closedloop::record::RecordError>() {
        return Some(record(r));
    }
    let data = e.is::<std::io::Error>()
        || e.is::<serde_json::Error>()
        || e.is::<crate::video::record::RecordError>()
        || e.is::<crate::video::decode::DecodeError>()
        || e.is::<crate::flightlog::LogError>()
        || e.is::<crate::flightlog::RerunError>()
        || e.is::<crate::pano::PanoError>()
        || e.is::<crate::plot::PlotError>();
    data.then_some(DATA)
}

fn model(m: &crate::model::ModelError) -> u8 {
    use crate::model::ModelError;
    match m {
        ModelError::Io { .. } => DATA,
        ModelError::BadInput(_) | ModelError::BadArch(_) => USAGE,
        _ => MODEL,
    }
}

fn world(w: &crate::world::WorldError) -> u8 {
    match w {
        crate::world::WorldError::BadParams(_) => USAGE,
        _ => DATA,
    }
}

fn record(r: &crate::closedloop::record::RecordError) -> u8 {
    use crate::closedloop::record::RecordError;
    match r {
        RecordError::World(w) => world(w),
        RecordError::Settings(_) => USAGE,
        _ => DATA,
    }
}

fn dataset(d: &crate::dataset::DatasetError) -> u8 {
    match d {
        crate::dataset::DatasetError::Config(_) => USAGE,
        _ => DATA,
    }
}

fn offline_eval(v: &crate::eval::EvalError) -> u8 {
    use crate::eval::EvalError;
    match v {
        EvalError::Dataset(d) => dataset(d),
        EvalError::Model(m) => model(m),
        _ => DATA,
    }
}

fn closed_loop(v: &crate::closedloop::eval::EvalError) -> u8 {
    use crate::closedloop::eval::EvalError;
    match v {
        EvalError::World(w) => world(w),
        EvalError::Model(m) => model(m),
        EvalError::Bad(_) => USAGE,
        EvalError::Record(r) => record(r),
    }
}

/// `None` for a failure of the tensor library itself (exit 1).
#[cfg(feature = "train")]
fn train(t: &crate::train::TrainError) -> Option<u8> {
    use crate::train::TrainError;
    match t {
        TrainError::Config(_) => Some(USAGE),
        TrainError::Dataset(d) => Some(dataset(d)),
        TrainError::Shape(_) => None,
        TrainError::Model(m) => Some(model(m)),
        TrainError::Views { source, .. } => Some(record(source)),
        TrainError::Io { .. } | TrainError::Checkpoint(_) => Some(DATA),
        TrainError::Eval(v) => Some(offline_eval(v)),
    }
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
