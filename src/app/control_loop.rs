//! The control loop: feeds the [`Flight`] from channels on tokio's clock and carries out its
//! outputs (rc to the link, commands on their own tasks, records to the flight log, status to the
//! UI). It decides nothing itself.

use super::*;

pub(super) struct LoopOutput {
    pub(super) result: anyhow::Result<()>,
    pub(super) latencies: Vec<u64>,
    pub(super) auto_seconds: f64,
    pub(super) rc_rate_hz: f64,
    pub(super) ended_by: String,
}

type Done = (Action, Result<(), LinkError>);

/// Lines the log pane keeps.
const LOG_LINES: usize = 100;

/// Feeds the [`Flight`] from channels on tokio's clock and carries out what it answers: rc to
/// the link, commands on their own tasks, records to the flight log, status to the UI.
pub(super) struct ControlLoop {
    link: Link,
    shared: Arc<Shared>,
    slot: Arc<FrameSlot>,
    log: FlightLog,
    t0: Instant,
    status: watch::Sender<Option<Status>>,
    flight: Flight,
    /// The log pane's lines, oldest first (at most [`LOG_LINES`]).
    pane: std::collections::VecDeque<(LogLevel, String)>,
    show_help: bool,
    frame_seq: u64,
    done_tx: mpsc::Sender<Done>,
    reconnect_tx: mpsc::Sender<Option<String>>,
}

pub(super) struct LoopChannels {
    keys: mpsc::Receiver<Key>,
    preds: mpsc::Receiver<PredSample>,
    done: mpsc::Receiver<Done>,
    reconnected: mpsc::Receiver<Option<String>>,
}

impl ControlLoop {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        cfg: &FlyConfig,
        link: Link,
        shared: Arc<Shared>,
        slot: Arc<FrameSlot>,
        log: FlightLog,
        t0: Instant,
        status: watch::Sender<Option<Status>>,
        keys: mpsc::Receiver<Key>,
        preds: mpsc::Receiver<PredSample>,
    ) -> (ControlLoop, LoopChannels) {
        let (done_tx, done) = mpsc::channel(8);
        let (reconnect_tx, reconnected) = mpsc::channel(2);
        let ctl = ControlLoop {
            link,
            shared,
            slot,
            log,
            t0,
            status,
            flight: Flight::new(cfg.flight()),
            pane: std::collections::VecDeque::new(),
            show_help: false,
            frame_seq: 0,
            done_tx,
            reconnect_tx,
        };
        let ch = LoopChannels {
            keys,
            preds,
            done,
            reconnected,
        };
        (ctl, ch)
    }

    fn now_us(&self) -> u64 {
        micros(self.t0, now())
    }

    /// A line in the log pane and the flight log (the flight's notes, model warnings).
    pub(super) fn say(&mut self, level: LogLevel, text: String) {
        self.say_at(self.now_us(), level, text);
    }

    /// [`ControlLoop::say`] for a line that happened at `t_us` (a note of the step at `t_us`).
    fn say_at(&mut self, t_us: u64, level: LogLevel, text: String) {
        self.log.log(Record::Note {
            t_us,
            text: text.clone(),
        });
        self.pane.push_back((level, text));
        if self.pane.len() > LOG_LINES {
            self.pane.pop_front();
        }
    }

    /// A key the UI handles itself: the help overlay, the recording key's hint.
    fn ui_key(&mut self, key: Key) {
        match key {
            Key::Help => self.show_help = !self.show_help,
            Key::ToggleRecording => {
                self.say(LogLevel::Warn, crate::ui::words::RECORDING_IS_A_FLAG.into());
            }
            _ => {}
        }
        self.publish(self.now_us());
    }

    /// One input into the flight; its outputs carried out and logged with it. Returns the
    /// flight's ending, if this was it.
    fn step(&mut self, t_us: u64, input: Input) -> Option<Ending> {
        let mut out = Vec::new();
        self.flight.step(t_us, input.clone(), &mut out);
        let end = self.carry_out(t_us, &out);
        self.shared
            .airborne
            .store(self.flight.airborne(), Ordering::Relaxed);
        if !out.is_empty() {
            self.publish(t_us);
        }
        self.log.log(Record::Step {
            t_us,
            input,
            outputs: out,
        });
        end
    }

    fn carry_out(&mut self, t_us: u64, out: &[Output]) -> Option<Ending> {
        let mut end = None;
        for o in out {
            match o {
                Output::Rc {
                    rc,
                    mode,
                    hold,
                    terms,
                    frame_seq,
                    latency_us,
                    action,
                } => {
                    if let Err(e) = self.link.rc(*rc) {
                        tracing::warn!(%e, "rc not sent");
                    }
                    self.log.log(Record::Control {
                        t_us,
                        mode: *mode,
                        hold: *hold,
                        rc: *rc,
                        terms: *terms,
                        frame_seq: *frame_seq,
                        latency_us: *latency_us,
                        action: *action,
                    });
                }
                Output::Send { action } => {
                    let (a, link, done) = (*action, self.link.clone(), self.done_tx.clone());
                    tokio::spawn(async move {
                        let r = match a {
                            Action::Takeoff => link.send(Command::Takeoff).await.map(|_| ()),
                            Action::Land => link.send(Command::Land).await.map(|_| ()),
                            Action::Emergency => link.emergency().await,
                        };
                        let _ = done.send((a, r)).await;
                    });
                }
                Output::Reconnect => {
                    let (link, tx) = (self.link.clone(), self.reconnect_tx.clone());
                    tokio::spawn(async move {
                        // `command` (+ `port`: a rebooted drone forgot it), then `streamon`.
                        let r = async {
                            link.enter_sdk(1).await?;
                            link.send(Command::StreamOn).await
                        }
                        .await;
                        let _ = tx.send(r.err().map(|e| crate::exit::causes(&e))).await;
                    });
                }
                Output::Note { note } => {
                    let (level, text) = crate::ui::words::note(note);
                    self.say_at(t_us, level, text);
                }
                Output::Request { request, refused } => self.log.log(Record::Key {
                    t_us,
                    action: format!("{request:?}"),
                    refused: refused.map(|r| r.to_string()),
                }),
                Output::End { ending } => end = Some(*ending),
            }
        }
        end
    }

    /// The state line now in the link's watch, as an input.
    fn state_input(&self) -> Option<Input> {
        let st = self.link.state();
        let st = st.borrow();
        st.as_ref().map(|s| Input::State {
            at_us: micros(self.t0, s.at),
            yaw: s.state.yaw,
            tof: s.state.tof,
            h: s.state.h,
            bat: s.state.bat,
            vgx: s.state.vgx,
            vgy: s.state.vgy,
        })
    }

    pub(super) async fn run(
        mut self,
        mut ch: LoopChannels,
        cancel: CancellationToken,
        panic_after: Option<Duration>,
    ) -> LoopOutput {
        let started = now();
        let mut state = self.link.state();
        let mut state_open = true;
        let mut result = Ok(());
        let ended_by = loop {
            let wake = self.t0 + Duration::from_micros(self.flight.next_wake_us());
            let input = tokio::select! {
                biased;
                _ = cancel.cancelled() => break "cancelled".to_string(),
                Some((action, r)) = ch.done.recv() => Input::Done {
                    action,
                    error: r.err().map(|e| crate::exit::causes(&e)),
                },
                Some(error) = ch.reconnected.recv() => Input::Reconnected { error },
                Some(key) = ch.keys.recv() => match key.operator() {
                    Some(op) => Input::Operator { op },
                    None => {
                        self.ui_key(key);
                        continue;
                    }
                },
                r = state.changed(), if state_open => {
                    if r.is_err() {
                        state_open = false;
                        continue;
                    }
                    state.borrow_and_update();
                    match self.state_input() {
                        Some(i) => i,
                        None => continue,
                    }
                },
                Some(p) = ch.preds.recv() => {
                    self.log.log(Record::Frame {
                        t_us: self.now_us(),
                        seq: p.seq,
                        arrival_us: micros(self.t0, p.arrival),
                        decode_us: p.decode_us,
                        convert_us: p.convert_us,
                        infer_us: p.infer_us,
                        y: p.y,
                        degrees: p.degrees,
                        confidence: p.confidence,
                    });
                    Input::Prediction {
                        seq: p.seq,
                        arrival_us: micros(self.t0, p.arrival),
                        y: p.y,
                        degrees: p.degrees,
                        confidence: p.confidence,
                    }
                },
                _ = tokio::time::sleep_until(tokio::time::Instant::from_std(wake)) => Input::Tick,
            };
            let t = self.now_us();
            if let Some(p) = panic_after {
                if now().saturating_duration_since(started) >= p {
                    panic!("injected panic (test of the shutdown path)");
                }
            }
            // A frame decoded since the last step (with or without its prediction).
            if let Some(f) = self.slot.latest() {
                if f.seq > self.frame_seq {
                    self.frame_seq = f.seq;
                    let arrival_us = micros(self.t0, f.last_arrival);
                    let frame = Input::Frame {
                        seq: f.seq,
                        arrival_us,
                    };
                    if let Some(end) = self.step(t, frame) {
                        break self.ending(end, &mut result);
                    }
                }
            }
            if let Some(end) = self.step(t, input) {
                break self.ending(end, &mut result);
            }
        };
        let elapsed = now()
            .saturating_duration_since(started)
            .as_secs_f64()
            .max(1e-3);
        let rc = self.link.counters().session.rc_sent;
        LoopOutput {
            result,
            latencies: self.flight.latencies_us().to_vec(),
            auto_seconds: self.flight.auto_time().as_secs_f64(),
            rc_rate_hz: rc as f64 / elapsed,
            ended_by,
        }
    }

    fn ending(&self, ending: Ending, result: &mut anyhow::Result<()>) -> String {
        let (ended_by, failure) = crate::ui::words::ending(ending);
        if let Some(f) = failure {
            *result = Err(anyhow::Error::new(crate::exit::DroneError(f)));
        }
        ended_by
    }

    fn publish(&self, t_us: u64) {
        let _ = self.status.send(Some(Status {
            flight: self.flight.status(t_us),
            show_help: self.show_help,
            log: self.pane.iter().cloned().collect(),
        }));
    }
}
