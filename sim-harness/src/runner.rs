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
    /// Link to the companion's low-level port.
    pub autopilot: Endpoint,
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
    #[error("cannot write {path}: {source}")]
    Output {
        path: String,
        source: std::io::Error,
    },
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

    let mut rx_garbage: std::collections::VecDeque<Vec<u8>> = std::collections::VecDeque::new();
    notify(&Notice::Started { real_time });
    let start = Instant::now();
    loop {
        if opts
            .stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            break;
        }
        for (h, m) in autopilot.poll() {
            sim.handle_autopilot(&h, &m);
        }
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
