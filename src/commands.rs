//! Subcommand runners: validated settings from the CLI's raw flags, a runtime, the work, a report.
//! `anyhow` lives here and in `main`, nowhere below.

use std::time::Duration;

use anyhow::{bail, Context};
use serde::Serialize;

use crate::cli::{DroneArgs, InfoArgs, SimArgs};
use crate::link::{Link, LinkConfig};
use crate::sim::{SimConfig, SimServer};
use crate::tello::command::{Command, Query};

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// A link configuration from the drone flags.
pub fn link_config(d: &DroneArgs) -> LinkConfig {
    LinkConfig {
        drone: d.drone,
        local: d.local,
        state_bind: d.state_bind,
        video_bind: Some(d.video_bind),
        ..LinkConfig::default()
    }
}

/// A simulator configuration from its flags.
pub fn sim_config(a: &SimArgs) -> anyhow::Result<SimConfig> {
    let secs = |what: &str, s: f32| -> anyhow::Result<Duration> {
        if !(0.0..=120.0).contains(&s) {
            bail!("{what} must be within 0..=120 s, got {s}");
        }
        Ok(Duration::from_secs_f32(s))
    };
    if !(0.0..=100.0).contains(&a.battery) {
        bail!("--battery must be within 0..=100, got {}", a.battery);
    }
    if !(0.0..=1.0).contains(&a.emergency_reply) {
        bail!(
            "--emergency-reply must be a probability in 0..=1, got {}",
            a.emergency_reply
        );
    }
    Ok(SimConfig {
        edu: a.edu,
        battery_start: a.battery,
        takeoff_time: secs("--takeoff-secs", a.takeoff_secs)?,
        land_time: secs("--land-secs", a.land_secs)?,
        emergency_reply_probability: a.emergency_reply,
        seed: a.seed,
        ..SimConfig::default()
    })
}

/// `tello-yaw sim`: serve until Ctrl-C.
pub fn sim(a: SimArgs) -> anyhow::Result<()> {
    let cfg = sim_config(&a)?;
    let rt = runtime()?;
    rt.block_on(async move {
        let server = SimServer::spawn(a.bind, cfg, None)
            .await
            .with_context(|| format!("binding {}", a.bind))?;
        eprintln!("simulated Tello on {} (Ctrl-C to stop)", server.addr());
        tokio::signal::ctrl_c()
            .await
            .context("waiting for Ctrl-C")?;
        let snap = server.snapshot();
        server.shutdown().await;
        eprintln!(
            "stopped: {} datagrams received, battery {:.0} %",
            snap.commands, snap.battery
        );
        Ok(())
    })
}

#[derive(Debug, Serialize)]
struct InfoReport {
    drone: String,
    battery: Option<i64>,
    sdk: Option<String>,
    serial: Option<String>,
    state: Option<crate::tello::State>,
    link: crate::link::LinkSnapshot,
}

/// `tello-yaw info`: SDK mode, a few reads, one state line.
pub fn info(a: InfoArgs) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        let link = Link::start(link_config(&a.drone), None).await?;
        link.enter_sdk(3)
            .await
            .with_context(|| format!("no answer to `command` from {}", a.drone.drone))?;
        let battery = link
            .send(Command::Query(Query::Battery))
            .await
            .ok()
            .and_then(|r| r.int());
        let sdk = link
            .send(Command::Query(Query::Sdk))
            .await
            .ok()
            .map(|r| r.to_string());
        let serial = link
            .send(Command::Query(Query::Serial))
            .await
            .ok()
            .map(|r| r.to_string());
        let mut st = link.state();
        let _ = tokio::time::timeout(Duration::from_secs(2), st.wait_for(|s| s.is_some())).await;
        let state = st.borrow().as_ref().map(|s| s.state.clone());
        let report = InfoReport {
            drone: a.drone.drone.to_string(),
            battery,
            sdk,
            serial,
            state,
            link: link.counters(),
        };
        link.close();
        if a.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!("drone    {}", report.drone);
            println!(
                "battery  {}",
                report.battery.map_or("?".into(), |b| format!("{b} %"))
            );
            println!("sdk      {}", report.sdk.as_deref().unwrap_or("?"));
            println!("serial   {}", report.serial.as_deref().unwrap_or("?"));
            match &report.state {
                Some(s) => println!("state    {}", s.encode(s.mid.is_some()).trim_end()),
                None => println!("state    none received (is UDP 8890 blocked by a firewall?)"),
            }
        }
        Ok(())
    })
}
