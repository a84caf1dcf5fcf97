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

/// A stand-in for PX4's commander, by its rules: DO_SET_MODE to OFFBOARD is accepted only
/// after 1 s of setpoints at 2 Hz or more (refused otherwise), arming only in OFFBOARD; the
/// mode and arming go out in 1 Hz heartbeats and in the acks, its attitude at 50 Hz (the
/// `Onboard` MAVLink mode's stream).
struct Px4Commander {
    armed: bool,
    main_mode: u8,
    stream_since_s: Option<f64>,
    last_setpoint_s: f64,
    refuse_arm: bool,
    /// Each message the loop sent, with its time.
    sent: Vec<(f64, LowLevelMsg)>,
    mode_requests_refused: u32,
}

impl Px4Commander {
    fn new() -> Self {
        Self {
            armed: false,
            main_mode: 3, // POSCTL
            stream_since_s: None,
            last_setpoint_s: f64::NEG_INFINITY,
            refuse_arm: false,
            sent: Vec::new(),
            mode_requests_refused: 0,
        }
    }

    fn heartbeat(&self, t_s: f64) -> Input {
        Input::LowLevelHeartbeat {
            t_s,
            armed: self.armed,
            custom_mode: u32::from(self.main_mode) << 16,
        }
    }

    /// Takes what the loop sent at `t_s` and returns PX4's answers for the next step.
    fn receive(&mut self, t_s: f64, out: &Outputs) -> Vec<Input> {
        let mut replies = Vec::new();
        for m in &out.low_level {
            self.sent.push((t_s, *m));
            match m {
                LowLevelMsg::Attitude(_) => {
                    if t_s - self.last_setpoint_s > 0.5 {
                        self.stream_since_s = Some(t_s);
                    }
                    self.last_setpoint_s = t_s;
                }
                LowLevelMsg::RequestOffboard => {
                    let ok = self.stream_since_s.is_some_and(|s| t_s - s >= 1.0);
                    if ok {
                        self.main_mode = 6;
                    } else {
                        self.mode_requests_refused += 1;
                    }
                    replies.push(Input::LowLevelAck {
                        t_s,
                        command: LowLevelCommand::SetMode,
                        accepted: ok,
                        result: if ok { 0 } else { 1 },
                    });
                }
                LowLevelMsg::Arm(arm) => {
                    let ok = !*arm || (self.main_mode == 6 && !self.refuse_arm);
                    if ok {
                        self.armed = *arm;
                    }
                    replies.push(Input::LowLevelAck {
                        t_s,
                        command: LowLevelCommand::ArmDisarm,
                        accepted: ok,
                        result: if ok { 0 } else { 4 },
                    });
                }
                _ => {}
            }
        }
        replies
    }
}

fn px4_loop() -> FlightLoop<AnalyticController> {
    let mut cfg = FirmwareConfig::default();
    cfg.mavlink.low_level_protocol = crate::config::LowLevelProtocol::Px4;
    FlightLoop::new(
        &cfg,
        AnalyticController::from_config(&cfg, cfg.controller.period_s).unwrap(),
    )
    .unwrap()
}

/// Runs the loop at 100 Hz from `t0` for `n` steps against `px4`, with a mocap pose every
/// step, PX4's heartbeat every second and `extra` at the first step; returns the status texts.
fn fly_px4(
    f: &mut FlightLoop<AnalyticController>,
    px4: &mut Px4Commander,
    t0: f64,
    n: usize,
    mut extra: Vec<Input>,
) -> Vec<String> {
    let sh = ShellStatus::default();
    let mut out = Outputs::default();
    let mut replies = Vec::new();
    let mut said = Vec::new();
    for k in 0..n {
        let t = t0 + k as f64 * 0.01;
        let mut ins: Vec<Input> = std::mem::take(&mut replies);
        ins.push(Input::Mocap {
            t_s: t,
            capture_s: None,
            q: [1.0, 0.0, 0.0, 0.0],
            p: [0.0, 0.0, 0.05],
        });
        // PX4's onboard stream: attitude at 50 Hz, heartbeats at 1 Hz.
        if k % 2 == 0 {
            ins.push(Input::LowLevelAttitude {
                t_s: t,
                q: [1.0, 0.0, 0.0, 0.0],
                omega: [0.0; 3],
            });
        }
        if (t * 100.0).round() as i64 % 100 == 0 {
            ins.push(px4.heartbeat(t));
        }
        ins.append(&mut extra);
        f.step(t, &ins, &sh, &FrozenClock(t), &mut out);
        said.extend(texts(&out));
        replies = px4.receive(t, &out);
    }
    said
}

/// With PX4 as the low level, an arming asked for right after start-up waits for a second of
/// setpoints before it asks for OFFBOARD (PX4 never has to refuse it), arms after the switch
/// was accepted, and holds through PX4's slow heartbeats; mocap goes to PX4 as ODOMETRY at
/// the configured rate the whole time.
#[test]
fn px4_is_switched_to_offboard_after_proof_of_life_then_armed() {
    let mut f = px4_loop();
    let mut px4 = Px4Commander::new();
    let arm = Input::ArmDisarm {
        from: GCS,
        arm: true,
    };
    fly_px4(&mut f, &mut px4, 0.0, 20, vec![]);
    let said = fly_px4(&mut f, &mut px4, 0.2, 400, vec![arm]);
    assert_eq!(px4.mode_requests_refused, 0);
    assert!(
        said.contains(&"PX4 armed in OFFBOARD".to_string()),
        "{said:?}"
    );
    // Still armed 3 s on (the pose held still reads as a large disturbance, hence perhaps
    // the fallback; what matters here is that the slow heartbeats do not time the arming out).
    assert!(
        matches!(f.mode(), Mode::Nominal | Mode::Fallback(_)),
        "{:?}",
        f.mode()
    );
    assert!(px4.armed && px4.main_mode == 6);
    let first = |pred: &dyn Fn(&LowLevelMsg) -> bool| {
        px4.sent.iter().find(|(_, m)| pred(m)).map(|(t, _)| *t)
    };
    let setpoints = first(&|m| matches!(m, LowLevelMsg::Attitude(_))).unwrap();
    let mode = first(&|m| matches!(m, LowLevelMsg::RequestOffboard)).unwrap();
    let armed = first(&|m| matches!(m, LowLevelMsg::Arm(true))).unwrap();
    assert!(mode - setpoints >= 1.0 - 1e-9, "{setpoints} {mode}");
    assert!(armed > mode);
    // Setpoints at 2 Hz or more throughout, never a body-rate setpoint, and no disarm.
    let times: Vec<f64> = px4
        .sent
        .iter()
        .filter(|(_, m)| matches!(m, LowLevelMsg::Attitude(_)))
        .map(|(t, _)| *t)
        .collect();
    assert!(times.windows(2).all(|w| w[1] - w[0] <= 0.5 + 1e-9));
    assert!(!px4
        .sent
        .iter()
        .any(|(_, m)| matches!(m, LowLevelMsg::Setpoint(_) | LowLevelMsg::Arm(false))));
    // ODOMETRY at the configured rate (50 Hz) within one period.
    let odometry = px4
        .sent
        .iter()
        .filter(|(_, m)| matches!(m, LowLevelMsg::Odometry { .. }))
        .count() as f64;
    let span = 4.19;
    assert!((odometry - 50.0 * span).abs() <= 2.0, "{odometry}");
}

/// PX4 leaving OFFBOARD while armed (a pilot's switch, its own failsafe) hands the vehicle to
/// PX4: the loop disarms itself and reports it, and sends PX4 neither a disarm nor a new
/// OFFBOARD request.
#[test]
fn px4_leaving_offboard_hands_the_vehicle_to_px4() {
    let mut f = px4_loop();
    let mut px4 = Px4Commander::new();
    let arm = Input::ArmDisarm {
        from: GCS,
        arm: true,
    };
    fly_px4(&mut f, &mut px4, 0.0, 150, vec![]);
    fly_px4(&mut f, &mut px4, 1.5, 200, vec![arm]);
    assert_eq!(f.mode(), Mode::Nominal);
    let before = px4.sent.len();
    px4.main_mode = 2; // ALTCTL
    let said = fly_px4(&mut f, &mut px4, 3.5, 300, vec![]);
    assert!(
        said.contains(&"PX4 left OFFBOARD (mode 2): PX4 flies".to_string()),
        "{said:?}"
    );
    assert_eq!(f.mode(), Mode::Disarmed);
    assert!(px4.armed, "PX4 still flies");
    assert!(!px4.sent[before..]
        .iter()
        .any(|(_, m)| matches!(m, LowLevelMsg::Arm(_) | LowLevelMsg::RequestOffboard)));
}

/// A refused arming is reported once and given up at once: the loop disarms and does not
/// ask PX4 again.
#[test]
fn px4_refusing_to_arm_is_reported_and_the_arming_given_up() {
    let mut f = px4_loop();
    let mut px4 = Px4Commander::new();
    px4.refuse_arm = true;
    let arm = Input::ArmDisarm {
        from: GCS,
        arm: true,
    };
    fly_px4(&mut f, &mut px4, 0.0, 150, vec![]);
    let said = fly_px4(&mut f, &mut px4, 1.5, 20, vec![arm]);
    let refusals = said
        .iter()
        .filter(|s| s.as_str() == "PX4 refused to arm (result 4): arming given up")
        .count();
    assert_eq!(refusals, 1, "{said:?}");
    // Given up at once (well before the confirmation time), and never asked again.
    assert_eq!(f.mode(), Mode::Disarmed);
    fly_px4(&mut f, &mut px4, 1.7, 300, vec![]);
    let arms = px4
        .sent
        .iter()
        .filter(|(_, m)| matches!(m, LowLevelMsg::Arm(_)))
        .count();
    assert_eq!(arms, 1);
    assert!(!px4.armed);
}

/// Samples the observers and monitors refuse are counted in the logged counters: ESC speeds
/// of ESCs beyond the six rotors, an ESC_STATUS older than the last, and gyro rates older
/// than the last.
#[test]
fn refused_observer_samples_are_counted() {
    let mut f = fl();
    let mut out = Outputs::default();
    let sh = ShellStatus::default();
    let gyro = |t_s| Input::LowLevelAttitude {
        t_s,
        q: [1.0, 0.0, 0.0, 0.0],
        omega: [0.0; 3],
    };
    let esc = |t_s, first, rpm| Input::LowLevelEscStatus { t_s, first, rpm };
    let steps: [(f64, Vec<Input>); 4] = [
        (0.00, vec![gyro(0.00), esc(0.00, 0, [1000; 4])]),
        // ESCs 7 and 8 do not exist; 5 and 6 do.
        (
            0.01,
            vec![gyro(0.01), esc(0.01, 4, [1000, 1000, 1000, 1000])],
        ),
        // Both older than what came before.
        (0.02, vec![gyro(0.005), esc(0.005, 0, [1000; 4])]),
        (0.03, vec![gyro(0.03)]),
    ];
    let before = f.counters_record(0.0, &sh).observer_rejects;
    for (t, ins) in &steps {
        f.step(*t, ins, &sh, &FrozenClock(*t), &mut out);
    }
    assert_eq!(before, 0);
    assert_eq!(f.counters_record(0.03, &sh).observer_rejects, 2 + 1 + 1);
}
