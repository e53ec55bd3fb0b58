//! What a run did: each vehicle's outcome, the loop's timing, its verdict and
//! `run_summary.json`.
//!
//! The verdict of a real flight is the one `sim` applies ([`crate::record::verdict`]) to the
//! recorded telemetry (separation, tilt, divergence from each vehicle's own reference; not the
//! thrust, which is only the command sent), plus one reason per vehicle that was lost, released
//! (left OFFBOARD, rebooted), landed by the geofence, did not reach its landing slot, or did not
//! report landed and disarmed.

use crate::record::verdict::{Check, Reason, Verdict};
use crate::record::{Recorder, Summary};

/// What became of one vehicle.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VehicleOutcome {
    pub name: String,
    /// MAVLink network of the vehicle (its sysid space).
    pub network: String,
    pub sysid: u8,
    pub landed: bool,
    pub disarmed: bool,
    pub was_lost: bool,
    pub lost_at_end: bool,
    /// Left OFFBOARD in flight (pilot or failsafe) and was released to its autopilot.
    pub left_offboard: bool,
    /// Restarted (its telemetry clock went back) while under control, and was released.
    pub rebooted: bool,
    pub events: Vec<String>,
}

impl VehicleOutcome {
    /// `name [network/sysid N]`.
    pub fn label(&self) -> String {
        format!("{} [{}/sysid {}]", self.name, self.network, self.sysid)
    }

    /// `, LINK LOST, LEFT OFFBOARD, REBOOTED` as they apply (empty for a clean flight).
    pub fn flags(&self) -> String {
        [
            (self.was_lost, ", LINK LOST"),
            (self.left_offboard, ", LEFT OFFBOARD"),
            (self.rebooted, ", REBOOTED"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, s)| *s)
        .collect()
    }
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// Every sample, when the run was not streamed to a folder ([`super::RunOptions::out`]);
    /// the layout only otherwise.
    pub recorder: Recorder,
    /// The streamed flight's summary (written to `summary.json` in the output folder).
    pub summary: Option<Summary>,
    /// Every vehicle's position when the leaders started (the first sample of the mission).
    pub mission_start: Option<Vec<[f64; 3]>>,
    /// Writing the outputs failed (the flight itself went on).
    pub output_error: Option<String>,
    pub leader_of: Vec<usize>,
    pub outcomes: Vec<VehicleOutcome>,
    pub interrupted: bool,
    pub ticks: u64,
    pub missed_ticks: u64,
    pub loop_us_p50: f64,
    pub loop_us_p99: f64,
    /// When the leaders started (run clock, s), if they did.
    pub mission_t0: Option<f64>,
    /// Pass or fail, and why (module docs).
    pub verdict: Verdict,
}

impl RunReport {
    /// The flight's summary: the streamed one, or the one of the samples kept in memory.
    pub fn flight_summary(&self) -> Option<Summary> {
        match &self.summary {
            Some(s) => Some(s.clone()),
            None if self.recorder.samples.is_empty() => None,
            None => Some(self.recorder.summary(&self.leader_of)),
        }
    }

    /// The mission completed ([`RunReport::success`]) and the verdict passed: exit code 0.
    pub fn passed(&self) -> bool {
        self.success() && self.verdict.passed()
    }

    /// Every vehicle flew the mission and is down and disarmed, nobody was lost.
    pub fn success(&self) -> bool {
        !self.interrupted
            && self
                .outcomes
                .iter()
                .all(|o| !o.was_lost && !o.left_offboard && !o.rebooted && o.landed && o.disarmed)
    }
}

/// `run_summary.json`: what `swarmctl run` did, as the console prints it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    pub scenario: String,
    /// Every vehicle flew the mission and is down and disarmed, nobody was lost or released.
    pub success: bool,
    pub interrupted: bool,
    pub ticks: u64,
    pub missed_ticks: u64,
    pub loop_us_p50: f64,
    pub loop_us_p99: f64,
    pub mission_t0_s: Option<f64>,
    pub outcomes: Vec<VehicleOutcome>,
    /// Pass or fail, and why (module docs); exit code 1 on fail.
    pub verdict: Verdict,
}

impl RunReport {
    /// The serialisable part of the report.
    pub fn run_summary(&self, scenario: &str) -> RunSummary {
        RunSummary {
            scenario: scenario.to_string(),
            success: self.success(),
            interrupted: self.interrupted,
            ticks: self.ticks,
            missed_ticks: self.missed_ticks,
            loop_us_p50: self.loop_us_p50,
            loop_us_p99: self.loop_us_p99,
            mission_t0_s: self.mission_t0,
            outcomes: self.outcomes.clone(),
            verdict: self.verdict.clone(),
        }
    }
}

/// The verdict of a real flight: the reasons of its telemetry's verdict (`flight`, if it was
/// judged) and, per kind of failed outcome, one reason naming the first such vehicle and
/// counting them all (`value` vehicles, `limit` 0) (module docs).
pub fn run_verdict(flight: Option<&Verdict>, outcomes: &[VehicleOutcome]) -> Verdict {
    let mut own: Vec<Reason> = Vec::new();
    let mut note = |check: Check, o: &VehicleOutcome, what: &str| match own
        .iter_mut()
        .find(|x| x.check == check)
    {
        Some(x) => x.value += 1.0,
        None => own.push(Reason {
            check,
            who: o.name.clone(),
            t_s: f64::NAN,
            first_t_s: f64::NAN,
            value: 1.0,
            limit: 0.0,
            unit: "vehicles".into(),
            message: format!("{}: {what}", o.label()),
        }),
    };
    for o in outcomes {
        let landed_by = |why: &str| o.events.iter().any(|e| *e == format!("land ({why})"));
        if o.was_lost {
            note(Check::VehicleLost, o, "link lost in flight");
        }
        if o.rebooted {
            note(Check::Released, o, "rebooted in flight, released");
        } else if o.left_offboard {
            let what = "left OFFBOARD (pilot or failsafe), released";
            note(Check::Released, o, what);
        }
        if landed_by("geofence") {
            note(Check::Geofence, o, "left the geofence, landed where it was");
        }
        if landed_by("approach timeout") {
            let what = "landing slot not reached, landed where it was";
            note(Check::SlotNotReached, o, what);
        }
        let down = o.landed && o.disarmed;
        if !down && !o.lost_at_end {
            note(Check::NotDown, o, "did not report landed and disarmed");
        }
    }
    for r in own.iter_mut().filter(|r| r.value > 1.0) {
        r.message = format!("{} (and {} more)", r.message, r.value - 1.0);
    }
    let mut reasons: Vec<Reason> = flight.map_or(Vec::new(), |v| v.reasons.clone());
    reasons.extend(own);
    Verdict::from_reasons(reasons)
}
