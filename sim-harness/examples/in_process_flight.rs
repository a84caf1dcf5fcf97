//! The default scenario flown in-process on the virtual clock, with a stand-in companion on
//! the low-level link: a PD law on the true pose with gravity feed-forward, sending
//! SET_ATTITUDE_TARGET at 20 Hz (the firmware's NMPC plays this role in a real SIL run).
//! Writes the state log, summary and plots into the directory given (default `sim-out`).
//!
//! `cargo run -p fahex-sim --example in_process_flight -- /tmp/flight [SCENARIO.toml]`

use std::io::Write;

use fahex_sim::mavio::Msg;
use fahex_sim::scenario::Scenario;
use fahex_sim::sim::Sim;
use fahex_sim::standin::{arm, companion, heartbeat, PdCompanion};
use mavlink::dialects::common::MavCmd;
use nalgebra::Vector3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "sim-out".into()));
    std::fs::create_dir_all(&dir)?;
    let mut scenario = match std::env::args().nth(2) {
        Some(p) => Scenario::load(std::path::Path::new(&p))?,
        None => Scenario::default(),
    };
    scenario.real_time = false;
    let end_us = (scenario.duration_s * 1e6) as u64;
    let mut sim = Sim::new(scenario)?;
    sim.set_log(Box::new(std::fs::File::create(dir.join("state.csv"))?))?;
    let me = companion();
    let pd = PdCompanion {
        kp: 4.0,
        kd: 3.0,
        k_att: 2.5,
        max_accel_m_s2: 2.0,
    };
    let mut armed = false;
    while sim.now_us() < end_us {
        // The operator's messages: arm at its time, then the reference.
        let t = sim.now_s();
        for m in sim.outbox.gcs.drain(..) {
            if let Msg::COMMAND_LONG(c) = m {
                if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && c.param1 == 1.0 {
                    armed = true;
                }
            }
        }
        sim.outbox.autopilot.clear();
        sim.outbox.mocap.clear();
        sim.handle_autopilot(&me, &heartbeat());
        if armed && !sim.lowlevel.armed() {
            sim.handle_autopilot(&me, &arm(true));
        }
        if let (true, Some(r)) = (armed, sim.operator.reference_at(t)) {
            let cmd = pd.command(
                sim.plant.state(),
                &sim.plant.airframe,
                &Vector3::from(r.position_m),
            );
            sim.handle_autopilot(&me, &cmd);
        }
        let next = sim.now_us() + 50_000;
        sim.run_until(next);
    }
    let summary = sim.summary(Default::default());
    std::fs::File::create(dir.join("summary.json"))?
        .write_all(serde_json::to_string_pretty(&summary)?.as_bytes())?;
    let csv = std::fs::read_to_string(dir.join("state.csv"))?;
    for p in fahex_sim::plots::write_all(&csv, &dir)? {
        println!("{}", p.display());
    }
    for s in &summary.metrics.steps {
        println!(
            "step {} at {:.1} s: rise {:?} s, settling {:?} s, overshoot {:?} %, steady-state error {:.4} m",
            s.index, s.start_s, s.rise_time_s, s.settling_time_s, s.overshoot_pct, s.steady_state_error_m
        );
    }
    Ok(())
}
