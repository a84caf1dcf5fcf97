//! Tests of the flight loop.

use super::*;

fn fl() -> FlightLoop<AnalyticController> {
    let cfg = FirmwareConfig::default();
    FlightLoop::new(
        &cfg,
        AnalyticController::from_config(&cfg, cfg.controller.period_s).unwrap(),
    )
    .unwrap()
}

const GCS: Peer = Peer {
    system_id: 255,
    component_id: 190,
};

fn acks(out: &Outputs) -> Vec<AckResult> {
    out.gcs
        .iter()
        .filter_map(|m| match m {
            GcsMsg::Ack { result, .. } => Some(*result),
            _ => None,
        })
        .collect()
}

fn texts(out: &Outputs) -> Vec<String> {
    out.gcs
        .iter()
        .filter_map(|m| match m {
            GcsMsg::Status { text, .. } => Some(text.to_string()),
            _ => None,
        })
        .collect()
}

fn healthy_inputs(t: f64, ll_armed: bool) -> [Input; 2] {
    [
        Input::Mocap {
            t_s: t,
            capture_s: None,
            q: [1.0, 0.0, 0.0, 0.0],
            p: [0.0, 0.0, 0.8],
        },
        Input::LowLevelHeartbeat {
            t_s: t,
            armed: ll_armed,
            custom_mode: 0,
        },
    ]
}

/// While armed the observers' figures go to the ground station at the telemetry rate: the
/// external force and torque (zero on the ground, where they are held) and the mass they
/// imply (the model's), all finite.
#[test]
fn the_observers_figures_are_published_while_armed() {
    let mut f = fl();
    let mut out = Outputs::default();
    let sh = ShellStatus::default();
    let mut seen = std::collections::BTreeMap::new();
    for k in 0..100 {
        let t = 0.01 * k as f64;
        let mut ins = healthy_inputs(t, k > 5).to_vec();
        if k == 2 {
            ins.push(Input::ArmDisarm {
                from: GCS,
                arm: true,
            });
        }
        f.step(t, &ins, &sh, &FrozenClock(t), &mut out);
        assert_eq!(out.dropped, 0);
        for m in &out.gcs {
            if let GcsMsg::Named { name, value, .. } = m {
                seen.insert(*name, *value);
            }
        }
    }
    assert_eq!(f.mode(), Mode::Nominal);
    for name in [
        "ext_f_n", "ext_f_e", "ext_f_d", "ext_t_x", "ext_t_y", "ext_t_z",
    ] {
        let v = seen
            .get(name)
            .unwrap_or_else(|| panic!("{name} not published"));
        assert_eq!(*v, 0.0, "{name}");
    }
    let mass = seen["mass_est"];
    assert!((f64::from(mass) - 0.63).abs() < 1e-6, "{mass}");
}

#[test]
fn arming_needs_a_pose_and_a_link_and_is_acknowledged() {
    let mut f = fl();
    let mut out = Outputs::default();
    let sh = ShellStatus::default();
    let arm = Input::ArmDisarm {
        from: GCS,
        arm: true,
    };
    f.step(0.0, &[arm], &sh, &FrozenClock(0.0), &mut out);
    assert_eq!(acks(&out), [AckResult::TemporarilyRejected]);
    assert_eq!(texts(&out), ["arm refused: low-level link down"]);
    assert!(!out
        .low_level
        .iter()
        .any(|m| matches!(m, LowLevelMsg::Arm(true))));
    // Heartbeats go out on both links from the first step.
    assert!(out
        .low_level
        .iter()
        .any(|m| matches!(m, LowLevelMsg::Heartbeat { active: false })));
    assert!(out
        .gcs
        .iter()
        .any(|m| matches!(m, GcsMsg::Heartbeat { .. })));

    let unsupported = Input::UnsupportedCommand {
        from: GCS,
        command: 511,
    };
    let hb = Input::LowLevelHeartbeat {
        t_s: 0.01,
        armed: false,
        custom_mode: 0,
    };
    f.step(
        0.01,
        &[unsupported, hb, arm],
        &sh,
        &FrozenClock(0.01),
        &mut out,
    );
    assert_eq!(
        acks(&out),
        [AckResult::Unsupported, AckResult::TemporarilyRejected]
    );
    assert_eq!(texts(&out), ["arm refused: no fresh mocap pose"]);

    let mut t = 0.02;
    let mut ins = healthy_inputs(t, false).to_vec();
    ins.push(arm);
    f.step(t, &ins, &sh, &FrozenClock(t), &mut out);
    assert_eq!(acks(&out), [AckResult::Accepted]);
    assert_eq!(f.mode(), Mode::Nominal);
    assert!(out
        .low_level
        .iter()
        .any(|m| matches!(m, LowLevelMsg::Arm(true))));
    let armed_at = t;
    let mut first_setpoint = out.setpoint().map(|_| t);
    // The low-level never reports armed: the firmware re-sends, then gives up.
    let mut resent = 0;
    while t < 1.5 && f.mode() != Mode::Disarmed {
        t += 0.01;
        f.step(t, &healthy_inputs(t, false), &sh, &FrozenClock(t), &mut out);
        if first_setpoint.is_none() && out.setpoint().is_some() {
            first_setpoint = Some(t);
        }
        resent += out
            .low_level
            .iter()
            .filter(|m| matches!(m, LowLevelMsg::Arm(true)))
            .count();
        if texts(&out)
            .iter()
            .any(|s| s == "low-level did not arm: disarming")
        {
            t += 0.01;
            f.step(t, &healthy_inputs(t, false), &sh, &FrozenClock(t), &mut out);
            break;
        }
    }
    assert!(resent >= 3, "{resent}");
    let first = first_setpoint.expect("setpoints while armed");
    assert!(first - armed_at <= 0.05 + 1e-9, "first setpoint {first}");
    assert_eq!(f.mode(), Mode::Disarmed);
    assert!(t < 1.2, "{t}");
    assert!(out
        .low_level
        .iter()
        .any(|m| matches!(m, LowLevelMsg::Arm(false))));
}

#[test]
fn a_low_level_that_disarms_itself_disarms_the_loop() {
    let mut f = fl();
    let mut out = Outputs::default();
    let sh = ShellStatus::default();
    let mut ins = healthy_inputs(0.0, true).to_vec();
    ins.push(Input::ArmDisarm {
        from: GCS,
        arm: true,
    });
    f.step(0.0, &ins, &sh, &FrozenClock(0.0), &mut out);
    assert_eq!(f.mode(), Mode::Nominal);
    for k in 1..20 {
        let t = k as f64 * 0.01;
        f.step(t, &healthy_inputs(t, true), &sh, &FrozenClock(t), &mut out);
    }
    assert_eq!(f.mode(), Mode::Nominal);
    f.step(
        0.2,
        &healthy_inputs(0.2, false),
        &sh,
        &FrozenClock(0.2),
        &mut out,
    );
    assert!(texts(&out).contains(&"low-level disarmed itself: disarming".to_string()));
    f.step(
        0.21,
        &healthy_inputs(0.21, false),
        &sh,
        &FrozenClock(0.21),
        &mut out,
    );
    assert_eq!(f.mode(), Mode::Disarmed);
}

#[test]
fn mocap_clock_removes_delivery_jitter() {
    let mut c = MocapClock::default();
    // Captured every 10 ms, delivered 150 ms later with up to 40 ms of extra delay,
    // sometimes in bursts.
    let jitter = [0.0, 0.03, 0.04, 0.01, 0.0, 0.02, 0.04, 0.035, 0.0, 0.0];
    let mut prev = None;
    for (k, j) in jitter.iter().enumerate() {
        let cap = 100.0 + 0.01 * k as f64;
        let t = c.local_time(1.0 + 0.01 * k as f64 + 0.15 + j, Some(cap));
        if let Some(p) = prev {
            let dt: f64 = t - p;
            assert!((dt - 0.01).abs() < 2e-4, "{k}: {dt}");
        }
        prev = Some(t);
    }
    // A mocap clock running 10 % slow: the mapped time never lags reception by more
    // than the allowed excess.
    let mut c2 = MocapClock::default();
    for k in 0..500 {
        let t_rx = 0.01 * k as f64;
        let t = c2.local_time(t_rx, Some(1.0 + 0.009 * k as f64));
        assert!(t <= t_rx && t >= t_rx - MocapClock::MAX_EXCESS_S - 1e-12);
    }
    // Without stamps: the reception time.
    assert_eq!(c.local_time(5.0, None), 5.0);
    // A restarted mocap clock re-bases.
    let t = c.local_time(2.0, Some(3.0));
    assert_eq!(t, 2.0);
}

#[test]
fn security_rejections_are_reported_once_per_interval() {
    let mut f = fl();
    let mut out = Outputs::default();
    let mut sh = ShellStatus::default();
    sh.gcs.unsigned = 3;
    f.step(0.0, &[], &sh, &FrozenClock(0.0), &mut out);
    assert_eq!(texts(&out), ["security: 3 frames rejected"]);
    sh.mocap.wrong_source = 2;
    f.step(1.0, &[], &sh, &FrozenClock(1.0), &mut out);
    assert!(texts(&out).is_empty(), "rate-limited");
    f.step(5.5, &[], &sh, &FrozenClock(5.5), &mut out);
    assert_eq!(texts(&out), ["security: 5 frames rejected"]);
    let named: Vec<_> = out
        .gcs
        .iter()
        .filter_map(|m| match m {
            GcsMsg::Named { name, value, .. } => Some((*name, *value)),
            _ => None,
        })
        .collect();
    assert!(named.contains(&("rej_gcs", 3.0)) && named.contains(&("rej_mocap", 2.0)));
}
