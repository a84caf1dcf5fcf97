//! The program that runs the core on a flight controller: Simulation 5B of the NMPC as a closed
//! loop with the model as plant, each period's first input turned into a wrench and allocated to
//! the six rotors with saturation, and the analytic fallback law evaluated and allocated beside
//! it. The same code runs on the Cortex-M7 (`src/main.rs` on `thumbv7em-none-eabihf`) and on the
//! host, and the two runs are compared value by value (`scripts/mcu-qemu.sh`).
//!
//! Heap-free and `no_std`: the only large object is the NMPC workspace, which the caller places
//! (a static on the board).

#![no_std]

use fahex_core::alloc::{AllocError, Allocator};
use fahex_core::analytic::{AnalyticError, OptimalPd};
use fahex_core::lie::twist::physical_twist;
use fahex_core::manipulability::{gamma, special_point};
use fahex_core::model::{Structure, Vehicle};
use fahex_core::nmpc::{
    command, model_step, pose_from_psi, state_from_pose, NmpcError, Problem, Settings, ShiftFill,
    SolveStatus, State, Workspace,
};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Prediction horizon (stages).
pub const HORIZON: usize = 20;
/// L-BFGS memory (pairs), as in the ground benchmark of the flight configuration.
pub const MEMORY: usize = 8;
/// Control period T, s.
pub const PERIOD_S: f64 = 0.05;
/// Control periods the program runs (5 s of Simulation 5B).
pub const PERIODS: usize = 120;
/// Sideward tilt γ of the default vehicle's SCTR structure, rad (β = 0).
pub const GAMMA_RAD: f64 = 0.4234;

/// The flight configuration's workspace: the reference Riccati gains only.
pub type FlightWorkspace = Workspace<HORIZON, MEMORY>;

/// What can stop the loop (none of these happens on the shipped inputs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopError {
    /// The NMPC problem, a solve or a conversion failed.
    Nmpc(NmpcError),
    /// The structure has no usable allocation.
    Allocation(AllocError),
    /// The structure or its special point cannot be built.
    Structure,
    /// The analytic fallback law failed.
    Fallback(AnalyticError),
}

impl From<NmpcError> for LoopError {
    fn from(e: NmpcError) -> Self {
        LoopError::Nmpc(e)
    }
}

impl From<AllocError> for LoopError {
    fn from(e: AllocError) -> Self {
        LoopError::Allocation(e)
    }
}

impl From<AnalyticError> for LoopError {
    fn from(e: AnalyticError) -> Self {
        LoopError::Fallback(e)
    }
}

/// One control period's results.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    /// Period index, from 0.
    pub period: u32,
    /// Why the solver stopped.
    pub status: SolveStatus,
    /// L-BFGS iterations of the solve.
    pub iterations: u32,
    /// The applied input `u⊙_0` (Cayley acceleration).
    pub input: [f64; 6],
    /// Rotor thrusts for the NMPC's wrench after saturation, N.
    pub thrusts: [f64; 6],
    /// The analytic fallback's body acceleration `[a; α]` (gravity compensated), m/s², rad/s².
    pub fallback: [f64; 6],
    /// Rotor thrusts for the fallback's wrench after saturation, N.
    pub fallback_thrusts: [f64; 6],
}

/// Number of values in [`Record::values`].
pub const VALUES: usize = 24;

impl Record {
    /// All numbers of the record, in a fixed order: input, thrusts, fallback, fallback thrusts.
    pub fn values(&self) -> [f64; VALUES] {
        let mut v = [0.0; VALUES];
        let parts = [
            &self.input,
            &self.thrusts,
            &self.fallback,
            &self.fallback_thrusts,
        ];
        for (i, p) in parts.iter().enumerate() {
            v[6 * i..6 * i + 6].copy_from_slice(&p[..]);
        }
        v
    }
}

/// Everything the loop needs besides the workspace.
#[derive(Debug, Clone, Copy)]
pub struct Setup {
    /// The NMPC problem of Simulation 5B (unit weights, G = 9.8 m/s², unbounded).
    pub problem: Problem,
    /// Flight settings (Riccati-preconditioned L-BFGS, tolerance 1e-6, at most 2000 iterations).
    pub settings: Settings,
    /// The default vehicle (Table 3.2).
    pub vehicle: Vehicle,
    /// Wrench-to-thrust allocation of its SCTR structure.
    pub allocator: Allocator,
    /// The analytic fallback: the optimal law with `M = (ΓΓᵀ)⁻¹` at the special point.
    pub fallback: OptimalPd,
}

/// The initial state of Simulation 5B: `R₀ = I`, `p₀ = (10, 6, 0)` m, at rest.
pub fn initial_state() -> Result<State, LoopError> {
    Ok(state_from_pose(
        &Matrix3::identity(),
        &Vector3::new(10.0, 6.0, 0.0),
        &Vector6::zeros(),
        PERIOD_S,
    )?)
}

/// The problem, settings, vehicle, allocation and fallback of the run.
pub fn setup() -> Result<Setup, LoopError> {
    let i = Matrix6::identity();
    let problem = Problem::new(PERIOD_S, 9.8, &i, &i, &i)?;
    let settings = Settings {
        max_iterations: 2000,
        ..Settings::default()
    };
    let vehicle = Vehicle::table_3_2();
    let structure = Structure::sctr(&vehicle, 0.0, GAMMA_RAD).map_err(|_| LoopError::Structure)?;
    let allocator = Allocator::new(&structure)?;
    let sp = special_point(&structure).map_err(|_| LoopError::Structure)?;
    let g = gamma(&structure, &sp.point).map_err(|_| LoopError::Structure)?;
    let ggt = g * g.transpose();
    let fallback = OptimalPd::for_hexarotor(&ggt.diagonal(), 1.0)?;
    Ok(Setup {
        problem,
        settings,
        vehicle,
        allocator,
        fallback,
    })
}

/// The rotor wrench `[F; τ]` (body frame, N and N·m) that produces the body acceleration
/// `accel = [a; α]` (rotor part, without gravity) at the body twist `twist = [v; ω]`:
/// `F = m(a + ω × v)`, `τ = J α + ω × Jω`.
pub fn wrench(vehicle: &Vehicle, accel: &Vector6<f64>, twist: &Vector6<f64>) -> Vector6<f64> {
    let v = twist.fixed_rows::<3>(0).into_owned();
    let w = twist.fixed_rows::<3>(3).into_owned();
    let a = accel.fixed_rows::<3>(0).into_owned();
    let alpha = accel.fixed_rows::<3>(3).into_owned();
    let f = (a + w.cross(&v)) * vehicle.mass;
    let jw = vehicle.inertia * w;
    let tau = vehicle.inertia * alpha + w.cross(&jw);
    Vector6::new(f.x, f.y, f.z, tau.x, tau.y, tau.z)
}

/// One control period from state `x`: shift the warm start, solve, allocate the first input's
/// wrench, evaluate and allocate the fallback, and step the model to the next state.
pub fn period(
    s: &Setup,
    ws: &mut FlightWorkspace,
    x: &mut State,
    k: u32,
) -> Result<Record, LoopError> {
    ws.shift(&s.problem, ShiftFill::RepeatLast);
    let report = ws.solve(&s.problem, x, &s.settings, None)?;
    let u0 = ws.first_input();
    let twist = physical_twist(&x.twist, PERIOD_S);
    let cmd = command(&x.twist, PERIOD_S, &u0)?;
    let (thrusts, _) = s
        .allocator
        .allocate_saturating(&wrench(&s.vehicle, &cmd.accel, &twist))?;
    // The fallback law at the same error pose, with gravity compensated in the body frame.
    let (rot, pos) = pose_from_psi(&x.psi);
    let law = s.fallback.evaluate(&rot, &pos, &twist)?;
    let g = rot.transpose() * Vector3::new(0.0, 0.0, s.vehicle.gravity);
    let fb = law.accel + Vector6::new(g.x, g.y, g.z, 0.0, 0.0, 0.0);
    let (fallback_thrusts, _) = s
        .allocator
        .allocate_saturating(&wrench(&s.vehicle, &fb, &twist))?;
    *x = model_step(&s.problem, x, &u0)?;
    Ok(Record {
        period: k,
        status: report.status,
        iterations: report.iterations,
        input: u0.into(),
        thrusts,
        fallback: fb.into(),
        fallback_thrusts,
    })
}

/// A record as one line of text: `P <period> <status> <iterations>` and the values as the hex
/// digits of their IEEE-754 bits (exact on any target), space separated.
pub fn write_record<W: core::fmt::Write>(out: &mut W, r: &Record) -> core::fmt::Result {
    write!(
        out,
        "P {} {} {}",
        r.period,
        status_code(r.status),
        r.iterations
    )?;
    for v in r.values() {
        write!(out, " {:016x}", v.to_bits())?;
    }
    Ok(())
}

/// A short name of a solver status (`converged`, `max-iterations`, `deadline`, `failed`).
pub fn status_code(s: SolveStatus) -> &'static str {
    match s {
        SolveStatus::Converged => "converged",
        SolveStatus::MaxIterations => "max-iterations",
        SolveStatus::Deadline => "deadline",
        SolveStatus::NumericalFailure => "failed",
    }
}

/// Why a record line could not be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParseError {
    /// The line does not start with `P`.
    NotARecord,
    /// A field is missing or not a number.
    BadField(usize),
    /// More fields than a record has.
    TrailingField,
}

/// A record line of [`write_record`] back as `(period, status, iterations, values)`.
pub fn parse_record(line: &str) -> Result<(u32, &str, u32, [f64; VALUES]), ParseError> {
    let mut it = line.split_ascii_whitespace();
    if it.next() != Some("P") {
        return Err(ParseError::NotARecord);
    }
    let period = it
        .next()
        .and_then(|s| s.parse().ok())
        .ok_or(ParseError::BadField(1))?;
    let status = it.next().ok_or(ParseError::BadField(2))?;
    let iterations = it
        .next()
        .and_then(|s| s.parse().ok())
        .ok_or(ParseError::BadField(3))?;
    let mut values = [0.0; VALUES];
    for (i, v) in values.iter_mut().enumerate() {
        let bits = it
            .next()
            .and_then(|s| u64::from_str_radix(s, 16).ok())
            .ok_or(ParseError::BadField(4 + i))?;
        *v = f64::from_bits(bits);
    }
    if it.next().is_some() {
        return Err(ParseError::TrailingField);
    }
    Ok((period, status, iterations, values))
}
