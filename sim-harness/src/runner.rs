//! The I/O shell: opens the links, pumps bytes between them and the [`Sim`], paces the clock
//! (wall clock or as fast as possible) and writes the outputs (state log, events, summary).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fahex_core::config::InputError;

use crate::faults::SerialGarbage;
use crate::link::{Endpoint, Link, Opened};
use crate::mavio::Encoder;
use crate::scenario::Scenario;
use crate::sim::{Sim, Summary};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Link to the companion's low-level port; with `px4_sitl`, PX4 SITL's simulator link
    /// instead (e.g. `tcpin:127.0.0.1:4560`, where PX4 connects).
    pub autopilot: Endpoint,
    /// PX4 SITL is the low level: the plant takes its motor outputs, the clock steps in
    /// lockstep with it ([`crate::px4sim`]) and the companion talks to PX4, not to the harness.
    pub px4_sitl: bool,
    /// Link on which ATT_POS_MOCAP goes out.
    pub mocap: Endpoint,
    /// Ground-station link to the companion, if any.
    pub gcs: Option<Endpoint>,
    /// Overrides the scenario's duration, s.
    pub duration_s: Option<f64>,
    /// Overrides the scenario's pacing: run as fast as possible.
    pub as_fast_as_possible: bool,
    /// Where to write `state.csv`, `events.jsonl` and `summary.json`.
    pub out_dir: Option<PathBuf>,
    /// Also draw `pose.png`, `twist.png`, `thrusts.png` and `commands.png` there (with a
    /// trajectory also `tracking.png` and `tracking_3d.png`).
    pub plots: bool,
    /// Set from another thread to end the run early (the summary is still produced).
    pub stop: Option<Arc<AtomicBool>>,
}

/// Progress the caller may want to print.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    /// A link was opened; `opened` says how a peer reaches it.
    Opened {
        link: &'static str,
        endpoint: String,
        opened: Option<Opened>,
    },
    /// The clock started.
    Started { real_time: bool },
}

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scenario(#[from] InputError),
    #[error("cannot open the {link} link {endpoint}: {source}")]
    Link {
        link: &'static str,
        endpoint: String,
        source: std::io::Error,
    },
    #[error("PX4 SITL did not connect to {endpoint} within {timeout_s} s")]
    Px4NotConnected { endpoint: String, timeout_s: f64 },
    #[error("cannot write {path}: {source}")]
    Output {
        path: String,
        source: std::io::Error,
    },
}

/// PX4's clock at the harness's t = 0, µs (PX4 takes time 0 as "not started").
const PX4_CLOCK_OFFSET_US: u64 = 4000;
/// How long the clock waits for PX4's answer to one step (wall clock).
const PX4_ANSWER_TIMEOUT: Duration = Duration::from_millis(250);
/// How long PX4 SITL may take to connect to the simulator port (wall clock), s.
const PX4_CONNECT_TIMEOUT_S: f64 = 60.0;

/// Waits until PX4 SITL has connected to `link` (a `tcpin` endpoint).
fn wait_for_px4(link: &mut Link, ep: &Endpoint, stop: Option<&AtomicBool>) -> Result<(), RunError> {
    let t0 = Instant::now();
    while !link.connected() {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed))
            || t0.elapsed().as_secs_f64() > PX4_CONNECT_TIMEOUT_S
        {
            return Err(RunError::Px4NotConnected {
                endpoint: ep.to_string(),
                timeout_s: PX4_CONNECT_TIMEOUT_S,
            });
        }
        // Nothing arrives before the first HIL_SENSOR; reading only accepts the client.
        let _ = link.poll();
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

fn open(
    link: &'static str,
    ep: &Endpoint,
    notify: &mut dyn FnMut(&Notice),
) -> Result<Link, RunError> {
    let (l, opened) = Link::open(ep).map_err(|source| RunError::Link {
        link,
        endpoint: ep.to_string(),
        source,
    })?;
    notify(&Notice::Opened {
        link,
        endpoint: ep.to_string(),
        opened,
    });
    Ok(l)
}

fn create(dir: &std::path::Path, name: &str) -> Result<BufWriter<File>, RunError> {
    let path = dir.join(name);
    File::create(&path)
        .map(BufWriter::new)
        .map_err(|source| RunError::Output {
            path: path.display().to_string(),
            source,
        })
}

/// Runs `scenario` over real links until its duration is reached or `stop` is set.
pub fn run(
    mut scenario: Scenario,
    opts: &RunOptions,
    notify: &mut dyn FnMut(&Notice),
) -> Result<Summary, RunError> {
    if let Some(d) = opts.duration_s {
        scenario.duration_s = d;
    }
    if opts.as_fast_as_possible {
        scenario.real_time = false;
    }
    scenario.validate("scenario")?;
    let real_time = scenario.real_time;
    let end_us = (scenario.duration_s * 1e6).round() as u64;
    let ll = scenario.lowlevel;
    let mc = scenario.mocap.clone();
    let op = scenario.operator.clone();
    let mut garbage: Vec<SerialGarbage> = scenario
        .faults
        .iter()
        .enumerate()
        .filter_map(|(i, f)| SerialGarbage::new(f, scenario.seed.wrapping_add(0xFA17 + i as u64)))
        .collect();
    let mut sim = Sim::new(scenario)?;

    if let Some(dir) = &opts.out_dir {
        std::fs::create_dir_all(dir).map_err(|source| RunError::Output {
            path: dir.display().to_string(),
            source,
        })?;
        let w = create(dir, "state.csv")?;
        sim.set_log(Box::new(w))
            .map_err(|source| RunError::Output {
                path: dir.join("state.csv").display().to_string(),
                source,
            })?;
    }

    let mut autopilot = open("autopilot", &opts.autopilot, notify)?;
    let mut mocap = open("mocap", &opts.mocap, notify)?;
    let mut gcs = match &opts.gcs {
        Some(ep) => Some(open("gcs", ep, notify)?),
        None => None,
    };
    let mut enc_ll = Encoder::new(ll.system_id, ll.component_id);
    let mut enc_mc = Encoder::new(mc.system_id, mc.component_id);
    let mut enc_gcs = Encoder::new(op.system_id, op.component_id);

    if opts.px4_sitl {
        sim.attach_px4(PX4_CLOCK_OFFSET_US)?;
        wait_for_px4(&mut autopilot, &opts.autopilot, opts.stop.as_deref())?;
    }
    let mut rx_garbage: std::collections::VecDeque<Vec<u8>> = std::collections::VecDeque::new();
    notify(&Notice::Started { real_time });
    let start = Instant::now();
    let mut px4_wait: Option<Instant> = None;
    loop {
        if opts
            .stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            break;
        }
        for (h, m) in autopilot.poll() {
            if opts.px4_sitl {
                sim.handle_px4(&m);
            } else {
                sim.handle_autopilot(&h, &m);
            }
        }
        // Lockstep: the clock stands while PX4 computes its answer, up to a timeout.
        if sim.waiting_for_px4() {
            let since = *px4_wait.get_or_insert_with(Instant::now);
            if since.elapsed() < PX4_ANSWER_TIMEOUT {
                std::thread::sleep(Duration::from_micros(50));
                continue;
            }
            if let Some(px) = sim.px4() {
                px.skip();
            }
        }
        px4_wait = None;
        // Garbage "received" from the companion goes in between frames, ahead of what
        // arrives next; garbage toward it goes out after this round's frames.
        let mut to_companion = Vec::new();
        for g in &mut garbage {
            for b in g.due(sim.now_s()) {
                if b.to_companion {
                    to_companion.push(b.bytes);
                } else {
                    rx_garbage.push_back(b.bytes);
                }
            }
        }
        while let Some(b) = rx_garbage.front() {
            if !autopilot.inject_received(b) {
                break;
            }
            rx_garbage.pop_front();
        }
        if let Some(g) = gcs.as_mut() {
            for (h, m) in g.poll() {
                sim.handle_gcs(&h, &m);
            }
        }
        // Nothing is expected on the mocap link; reading keeps a udpin peer address fresh.
        let _ = mocap.poll();

        let target = if real_time {
            start.elapsed().as_micros() as u64
        } else {
            sim.now_us() + 1000
        };
        sim.run_until(target.min(end_us));

        for m in sim.outbox.autopilot.drain(..) {
            autopilot.send(&mut enc_ll, &m);
        }
        for b in &to_companion {
            autopilot.send_garbage(b);
        }
        for m in sim.outbox.mocap.drain(..) {
            mocap.send(&mut enc_mc, &m);
        }
        let gcs_msgs: Vec<_> = sim.outbox.gcs.drain(..).collect();
        if let Some(g) = gcs.as_mut() {
            for m in &gcs_msgs {
                g.send(&mut enc_gcs, m);
            }
        }
        autopilot.flush();
        mocap.flush();
        if let Some(g) = gcs.as_mut() {
            g.flush();
        }
        if sim.now_us() + sim.dt_us() > end_us {
            break;
        }
        if real_time {
            std::thread::sleep(Duration::from_micros(300));
        }
    }

    let mut links = BTreeMap::new();
    links.insert("autopilot".to_string(), autopilot.stats());
    links.insert("mocap".to_string(), mocap.stats());
    if let Some(g) = &gcs {
        links.insert("gcs".to_string(), g.stats());
    }
    let summary = sim.summary(links);
    if let Some(dir) = &opts.out_dir {
        let mut ev = create(dir, "events.jsonl")?;
        let mut sm = create(dir, "summary.json")?;
        let werr = |source| RunError::Output {
            path: dir.display().to_string(),
            source,
        };
        for e in &summary.events {
            writeln!(ev, "{}", serde_json::to_string(e).unwrap_or_default()).map_err(werr)?;
        }
        ev.flush().map_err(werr)?;
        writeln!(
            sm,
            "{}",
            serde_json::to_string_pretty(&summary).unwrap_or_default()
        )
        .map_err(werr)?;
        sm.flush().map_err(werr)?;
        if opts.plots {
            let csv = std::fs::read_to_string(dir.join("state.csv")).map_err(werr)?;
            let perr = |e: crate::plots::PlotError| RunError::Output {
                path: e.path.clone(),
                source: std::io::Error::other(e.message),
            };
            crate::plots::write_all(&csv, dir).map_err(perr)?;
            if let Some(tr) = summary.tracking.as_ref().filter(|t| t.samples > 0) {
                crate::plots::write_tracking(&csv, dir, tr.start_s, tr.end_s).map_err(perr)?;
            }
        }
    }
    Ok(summary)
}
