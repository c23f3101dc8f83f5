//! The shutdown order that leaves the drone safe, whatever ended the flight.

use super::*;

/// What the shutdown did.
#[derive(Debug, Clone, Default)]
pub struct Shutdown {
    /// The steps as carried out.
    pub steps: Vec<String>,
    /// The drone is down: it was not airborne, `land` was answered, or fresh state says so.
    pub landed: bool,
}

/// `rc 0 0 0 0`, then `land` if airborne, then `streamoff`, then close the link.
pub async fn safe_shutdown(link: &Link, airborne: bool, log: &FlightLog, t0: Instant) -> Shutdown {
    let mut steps = Vec::new();
    let note = |s: String, steps: &mut Vec<String>| {
        log.log(Record::Note {
            t_us: micros(t0, now()),
            text: format!("shutdown: {s}"),
        });
        steps.push(s);
    };
    let _ = link.rc(Rc::HOVER);
    note("rc 0 0 0 0".into(), &mut steps);
    let mut landed = !airborne;
    if airborne {
        // One more try after a failure: `land` on a landed drone is harmless, a flying one
        // must come down.
        for attempt in ["land", "land again"] {
            match link.send(Command::Land).await {
                Ok(_) => {
                    note("land: ok".into(), &mut steps);
                    landed = true;
                    break;
                }
                Err(e) => note(
                    format!("{attempt}: {}", crate::exit::causes(&e)),
                    &mut steps,
                ),
            }
        }
        if !landed {
            let down = link.state().borrow().as_ref().is_some_and(|s| {
                now().saturating_duration_since(s.at) < crate::control::flight::FRESH_STATE
                    && s.state
                        .tof
                        .is_some_and(|t| t <= crate::control::flight::GROUND_TOF_CM)
            });
            if down {
                note(
                    "land: the drone reports it is on the ground".into(),
                    &mut steps,
                );
                landed = true;
            }
        }
    }
    link.set_in_control(false).await;
    match tokio::time::timeout(Duration::from_secs(3), link.send(Command::StreamOff)).await {
        Ok(Ok(_)) => note("streamoff: ok".into(), &mut steps),
        Ok(Err(e)) => note(
            format!("streamoff: {}", crate::exit::causes(&e)),
            &mut steps,
        ),
        Err(_) => note("streamoff: no reply".into(), &mut steps),
    }
    // Let the link task flush, then stop it.
    tokio::time::sleep(Duration::from_millis(20)).await;
    link.close();
    note("link closed".into(), &mut steps);
    Shutdown { steps, landed }
}
