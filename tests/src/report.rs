//! The metrics table of a flight, as text and as JSON.

use std::fmt::Write;

use fahex_firmware::mav::frame::RxSnapshot;
use serde_json::json;

use crate::flight::FlightOutcome;

fn opt(x: Option<f64>, digits: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        _ => "-".into(),
    }
}

/// Frames the firmware dropped on one link: malformed, rejected for security, or lost to a
/// full queue.
pub fn firmware_dropped(s: &RxSnapshot) -> u64 {
    u64::from(s.malformed()) + u64::from(s.security_rejects()) + u64::from(s.queue_full)
}

/// The harness's low-level failsafe events and the firmware's fallback and disarm transitions.
pub fn failsafe_lines(o: &FlightOutcome) -> Vec<String> {
    let mut v: Vec<String> = o
        .events
        .iter()
        .filter(|e| e.source == "lowlevel" && e.name() == "failsafe")
        .map(|e| {
            format!(
                "{:7.3} s  low-level failsafe ({})",
                e.t_s,
                e.field("reason").unwrap_or("?")
            )
        })
        .collect();
    v.extend(
        o.events
            .iter()
            .filter(|e| e.name() == "companion_text")
            .filter_map(|e| {
                let t = e.field("text")?;
                (t.starts_with("failsafe") || t.starts_with("recovered"))
                    .then(|| format!("{:7.3} s  firmware: {t}", e.t_s))
            }),
    );
    v.sort();
    v
}

/// The human-readable report: per-step metrics, the whole flight, safety, links, firmware
/// timing and the output folder.
pub fn render(o: &FlightOutcome) -> String {
    let s = &o.summary;
    let m = &s.metrics;
    let mut r = String::new();
    if o.px4_ulog.is_some() || o.pty_path.starts_with("udp") {
        let _ = writeln!(
            r,
            "flight: {:.1} s simulated in real time with PX4 SITL as the low level (the harness its simulator, in lockstep); firmware on PX4's onboard link {}, mocap and GCS over UDP on 127.0.0.1",
            s.sim_time_s, o.pty_path
        );
    } else {
        let _ = writeln!(
            r,
            "flight: {:.1} s simulated in real time; firmware on {} at {} baud, mocap and GCS over UDP on 127.0.0.1",
            s.sim_time_s,
            o.pty_path,
            crate::flight::SERIAL_BAUD
        );
    }
    let _ = writeln!(r, "firmware: {}", o.firmware_program);
    let _ = writeln!(r);
    let _ = writeln!(
        r,
        "step  start_s  target [x y z] m        rise_s  settle_s  overshoot_%  sse_m   rms_m   max_err_m"
    );
    for st in &m.steps {
        let _ = writeln!(
            r,
            "{:<5} {:<8.2} [{:5.2} {:5.2} {:5.2}]    {:<7} {:<9} {:<12} {:<7.3} {:<7.3} {:.3}",
            st.index,
            st.start_s,
            st.target_m[0],
            st.target_m[1],
            st.target_m[2],
            opt(st.rise_time_s, 2),
            opt(st.settling_time_s, 2),
            opt(st.overshoot_pct, 1),
            st.steady_state_error_m,
            st.rms_position_error_m,
            st.max_position_error_m,
        );
    }
    let _ = writeln!(
        r,
        "(rise 10-90 %, settling band 5 cm, sse = mean error over the step's last second)"
    );
    let _ = writeln!(r);
    let _ = writeln!(
        r,
        "flight      rms position error {:.3} m, rms attitude error {:.4} rad, peak tilt {:.4} rad ({:.2}°), armed {:.2} s",
        m.rms_position_error_m,
        m.rms_attitude_error_rad,
        m.peak_tilt_rad,
        m.peak_tilt_rad.to_degrees(),
        m.armed_time_s
    );
    let _ = writeln!(
        r,
        "            final position ({:.3}, {:.3}, {:.3}) m, armed at end: {}, touchdowns {}",
        s.final_position_m[0],
        s.final_position_m[1],
        s.final_position_m[2],
        if s.armed_at_end { "yes" } else { "no" },
        s.touchdowns
    );
    if let Some(t) = &s.tracking {
        tracking_lines(&mut r, t);
    }
    let fs = failsafe_lines(o);
    let _ = writeln!(
        r,
        "safety      rotor saturation {:.2} s, low-level failsafes {}, firmware failsafe transitions {}",
        s.saturation_time_s,
        s.failsafe_events,
        fs.iter().filter(|l| l.contains("firmware: failsafe")).count()
    );
    for l in &fs {
        let _ = writeln!(r, "            {l}");
    }
    let _ = writeln!(
        r,
        "setpoints   accepted {}, rejected {}; mocap samples {} captured, {} suppressed by dropouts",
        s.setpoints_accepted, s.setpoints_rejected, s.mocap_captured, s.mocap_dropouts
    );
    for (name, l) in &s.links {
        let _ = writeln!(
            r,
            "link {:<9} harness: in {} frames, out {}, dropped {} (crc {}, unknown {}, parse {}, sequence gaps {}, send drops {}), garbage {} B",
            name,
            l.frames_in,
            l.frames_out,
            l.dropped_frames(),
            l.crc_errors,
            l.unknown_messages,
            l.parse_errors,
            l.sequence_gaps,
            l.tx_dropped,
            l.garbage_bytes
        );
    }
    match &o.firmware {
        Some(f) => {
            if let Some(c) = &f.counters {
                for (name, l) in [
                    ("autopilot", &c.autopilot),
                    ("mocap", &c.mocap),
                    ("gcs", &c.gcs),
                ] {
                    let _ = writeln!(
                        r,
                        "link {:<9} firmware: accepted {}, dropped {} (malformed {}, security {}, queue full {}), send drops {}",
                        name,
                        l.accepted,
                        firmware_dropped(l),
                        l.malformed(),
                        l.security_rejects(),
                        l.queue_full,
                        l.tx_dropped
                    );
                }
            }
            let _ = writeln!(
                r,
                "firmware    {} control periods: NMPC {}, fallback {}; solves not converged {}",
                f.periods, f.nmpc_periods, f.fallback_periods, f.solves_not_converged
            );
            if let Some(t) = &f.solve_ms {
                let _ = writeln!(
                    r,
                    "            NMPC solve time min/median/p95/max {:.3}/{:.3}/{:.3}/{:.3} ms (mean {:.3} ms, {} solves)",
                    t.min, t.median, t.p95, t.max, t.mean, t.count
                );
            }
            if let Some(i) = &f.iterations {
                let _ = writeln!(
                    r,
                    "            iterations min/median/max {:.0}/{:.0}/{:.0}",
                    i.min, i.median, i.max
                );
            }
            if let Some(c) = &f.counters {
                let _ = writeln!(
                    r,
                    "            deadline overruns {}, solver failures {}, fallbacks {}, failsafe disarms {}, estimator rejects {}, observer rejects {}",
                    c.deadline_overruns, c.solver_failures, c.fallbacks, c.failsafe_disarms, c.estimator_rejects, c.observer_rejects
                );
            }
        }
        None => {
            let _ = writeln!(r, "firmware    no flight log");
        }
    }
    if let Some(l) = &o.firmware_report {
        let _ = writeln!(r, "            {l}");
    }
    let t = &o.telemetry;
    let _ = writeln!(
        r,
        "telemetry   {} frames at the ground-station socket ({} message types), crc errors {}, sequence gaps {}",
        t.frames,
        t.messages.len(),
        t.crc_errors,
        t.sequence_gaps
    );
    let _ = writeln!(r);
    let _ = writeln!(r, "outputs     {}", o.out_dir.display());
    let files = [
        (
            "state.csv",
            "true state, commands and reference at the log rate",
        ),
        (
            "events.jsonl",
            "arming, failsafes, operator and companion messages",
        ),
        ("summary.json", "the harness's metrics and link counters"),
        ("pose.png", "position and attitude against the reference"),
        ("twist.png", "velocity and body rate"),
        ("thrusts.png", "rotor thrusts, produced and commanded"),
        (
            "commands.png",
            "the firmware's body force and rate setpoints",
        ),
        (
            "tracking.png",
            "trajectory: x, y, z, roll, pitch, yaw against the reference",
        ),
        (
            "tracking_3d.png",
            "trajectory: reference and flown path in 3-D",
        ),
        (
            crate::flight::FIRMWARE_LOG,
            "the firmware's flight log (fahex_firmware::flightlog records)",
        ),
        ("firmware-stderr.txt", "the firmware's messages"),
        (
            crate::flight::PX4_ULOG,
            "PX4's ULog (pyulog, PX4 Flight Review)",
        ),
        (crate::flight::PX4_CONSOLE, "PX4's console"),
    ];
    for (f, what) in files {
        if o.out_dir.join(f).exists() {
            let _ = writeln!(r, "            {f:<20} {what}");
        }
    }
    r
}

/// The trajectory-tracking block of the report.
fn tracking_lines(r: &mut String, t: &crate::summary::TrackingMetrics) {
    let v3 = |a: [f64; 3]| format!("[{:.4} {:.4} {:.4}]", a[0], a[1], a[2]);
    let how = if t.streamed {
        "streamed by the operator"
    } else {
        "flown from the firmware's configuration"
    };
    let Some(ack) = t.arm_ack_s else {
        let _ = writeln!(
            r,
            "trajectory  {} waypoints, {how}: never armed (no arm acknowledgement), not scored",
            t.waypoints
        );
        return;
    };
    let _ = writeln!(
        r,
        "trajectory  {} waypoints, {how}; arm ack at {ack:.3} s, span {:.2}..{:.2} s, {} samples, armed {:.0} %",
        t.waypoints,
        t.start_s,
        t.end_s,
        t.samples,
        100.0 * t.armed_fraction
    );
    let _ = writeln!(
        r,
        "            position rms {:.4} m (x y z {} m), worst {:.4} m; lag {:.3} s, rms at that lag {:.4} m",
        t.position_rms_m,
        v3(t.position_rms_xyz_m),
        t.position_worst_m,
        t.lag_s,
        t.position_rms_at_lag_m
    );
    let _ = writeln!(
        r,
        "            attitude rms {:.4} rad (roll pitch yaw {} rad), worst {:.4} rad ({} rad)",
        t.attitude_rms_rad,
        v3(t.attitude_rms_rpy_rad),
        t.attitude_worst_rad,
        v3(t.attitude_worst_rpy_rad)
    );
}

/// The machine-readable report.
pub fn to_json(o: &FlightOutcome) -> serde_json::Value {
    json!({
        "out_dir": o.out_dir.display().to_string(),
        "pty": o.pty_path,
        "px4_ulog": o.px4_ulog.as_ref().map(|p| p.display().to_string()),
        "firmware_program": o.firmware_program,
        "harness": o.summary,
        "firmware": o.firmware,
        "firmware_report": o.firmware_report,
        "telemetry": o.telemetry,
        "failsafes": failsafe_lines(o),
    })
}
