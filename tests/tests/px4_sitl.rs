//! A real PX4 as the low level: PX4 SITL (headless, lockstep) with the harness as its
//! simulator, the firmware on PX4's onboard UDP link with the PX4 protocol, the seed
//! experiment shortened to one y step. Skips without a PX4 SITL build (`FAHEX_PX4_SITL`, or
//! `shared/px4-sitl/` beside the checkout) unless `FAHEX_REQUIRE_PX4_SITL` is set. PX4's ULog
//! is read back with pyulog (`tests/support/ulog_check.py`).

mod common;

use common::{binaries, exclusive, have_python_module, reference, short_scenario, test_dir};
use fahex_e2e::flight::{write_scenario, Flight, FlightOutcome, FlightSpec};
use fahex_e2e::px4::Px4Sitl;
use fahex_sim::scenario::Scenario;

/// Flies `sc` with PX4 SITL as the low level (outputs in the test folder `name`), or returns
/// `None` (the test skips) when there is no PX4 SITL build and none is required.
fn fly_with_px4(name: &str, sc: &Scenario) -> Option<FlightOutcome> {
    let px4 = match Px4Sitl::locate() {
        Ok(p) => p,
        Err(e) => {
            assert!(
                std::env::var_os("FAHEX_REQUIRE_PX4_SITL").is_none(),
                "PX4 SITL is required (FAHEX_REQUIRE_PX4_SITL is set): {e}"
            );
            eprintln!("skipped: {e}");
            return None;
        }
    };
    let _one = exclusive();
    let dir = test_dir(name);
    let scenario = write_scenario(&dir, "scenario.toml", sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("flight"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    spec.px4_sitl = Some(px4);
    Some(Flight::start(&binaries(), &spec).unwrap().finish().unwrap())
}

#[test]
fn one_y_step_with_px4_sitl_as_the_low_level() {
    let target = [0.0, -1.0, 0.8];
    // Armed at 3 s: PX4 accepts arming once its estimator has aligned and fuses the mocap.
    let sc = short_scenario(
        17.0,
        3.0,
        vec![reference(0.0, [0.0, 0.0, 0.8]), reference(7.0, target)],
    );
    let Some(o) = fly_with_px4("px4_sitl", &sc) else {
        return;
    };
    let report = fahex_e2e::report::render(&o);
    let s = &o.summary;
    let step = s
        .metrics
        .steps
        .iter()
        .find(|st| st.target_m == target)
        .expect("the y step in the metrics");
    eprintln!(
        "PX4 SITL: y step settled in {:?} s, sse {:.4} m, peak tilt {:.3} rad, lockstep {:?}",
        step.settling_time_s, step.steady_state_error_m, s.metrics.peak_tilt_rad, s.px4_sim
    );
    // The step settles to 5 cm with 1 cm steady-state error, level and without a failsafe.
    assert!(step.settling_time_s.is_some(), "{report}");
    assert!(step.steady_state_error_m <= 0.01, "{report}");
    assert!(s.metrics.peak_tilt_rad < 0.3, "{report}");
    assert!(s.armed_at_end && s.touchdowns == 0, "{report}");
    assert_eq!(s.failsafe_events, 0, "{report}");
    // PX4's ESC telemetry (ESC_STATUS at 10 Hz on the Onboard link, speeds that follow its
    // outputs) names no rotor, and neither do the dynamics.
    let fw = o.firmware.as_ref().expect("firmware log");
    assert!(
        fw.events.iter().all(|e| !e.text.starts_with("rotor ")),
        "{:?}",
        fw.events
    );
    // Lockstep: PX4 answered (nearly) every step, and no output was non-finite.
    let lockstep = s.px4_sim.expect("the simulator counters");
    assert!(
        lockstep.answers * 100 >= lockstep.steps * 98,
        "{lockstep:?}"
    );
    assert!(lockstep.missed * 100 <= lockstep.steps, "{lockstep:?}");
    assert_eq!(lockstep.non_finite, 0);

    // PX4's own log says it flew armed in OFFBOARD, fusing the forwarded mocap.
    let ulog = o.px4_ulog.clone().expect("PX4's ULog");
    if !have_python_module("pyulog", "pyulog", "FAHEX_REQUIRE_PX4_SITL") {
        return;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/support/ulog_check.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(&ulog)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("PX4's ULog: {v}");
    let armed_s = s.metrics.armed_time_s;
    assert!(
        v["offboard_armed_s"].as_f64().unwrap() > armed_s - 1.0,
        "{v} vs armed {armed_s} s"
    );
    // The firmware's attitude setpoints at its 20 Hz control rate.
    assert!(v["attitude_setpoint_hz"].as_f64().unwrap() >= 15.0, "{v}");
    // The logger keeps vehicle_visual_odometry at about 30 Hz of the 50 Hz forwarded.
    assert!(v["odometry_hz"].as_f64().unwrap() >= 20.0, "{v}");
    // Fused: EKF2's local position stays with the simulator's truth (no GPS, no magnetometer:
    // without the vision data it would drift by metres).
    assert!(
        v["max_position_estimate_error_m"].as_f64().unwrap() < 0.1,
        "{v}"
    );
    // Hovering takes about m g / (6 f_max cos γ) of PX4's normalised collective (up = −z).
    let hover = 0.63 * 9.81 / (18.0 * 0.4234f64.cos());
    let tz = v["thrust_z"].as_f64().unwrap();
    assert!((tz + hover).abs() < 0.1 * hover, "{tz} vs −{hover}");
}

/// The operator's disarm in flight, accepted by the firmware, stops PX4's motors: the firmware
/// sends PX4's forced disarm, which PX4 carries out in the air (a plain one it refuses).
#[test]
fn a_disarm_in_flight_stops_px4s_motors() {
    let mut sc = short_scenario(11.0, 3.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    sc.operator.disarm_at_s = Some(8.0);
    let Some(o) = fly_with_px4("px4_sitl_disarm", &sc) else {
        return;
    };
    let report = fahex_e2e::report::render(&o);
    let s = &o.summary;
    // Airborne at the disarm, on the floor afterwards with PX4 disarmed.
    assert!(s.metrics.armed_time_s > 4.0, "{report}");
    assert!(!s.armed_at_end, "{report}");
    assert_eq!(s.touchdowns, 1, "{report}");
    let landed = o
        .events
        .iter()
        .find(|e| e.name() == "touchdown")
        .map(|e| e.t_s)
        .expect("a touchdown");
    assert!(
        (8.0..9.5).contains(&landed),
        "touchdown at {landed} s\n{report}"
    );
    let console = std::fs::read_to_string(o.out_dir.join(fahex_e2e::flight::PX4_CONSOLE)).unwrap();
    assert!(
        console.contains("Disarmed by external command"),
        "{console}"
    );
    assert!(!console.contains("Disarming denied"), "{console}");
}
