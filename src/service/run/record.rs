//! The flight's recording: streamed to the output folder as it flies (bounded memory, however
//! long the flight), or kept in memory when no folder is given (tests).

use std::path::Path;

use tracing::error;

use crate::record::stream::Streamer;
use crate::record::{verdict, Limits, Recorder, Sample, Scenario, Summary, Verdict};

pub(super) struct Record {
    /// The flight's layout; its samples are kept only when nothing is streamed.
    recorder: Recorder,
    /// `Some` while streaming; a failed write ends the stream, and the flight goes on
    /// unrecorded (it is logged).
    stream: Option<Streamer>,
    streaming: bool,
    /// The newest sample (the closest pair shown to the GCS, the summary's final state).
    last: Option<Sample>,
    /// Every vehicle's position at the first sample of the mission.
    pub mission_start: Option<Vec<[f64; 3]>>,
    /// The first write error, if any.
    error: Option<String>,
    /// What the flight is judged against (the stream judges as it goes; in memory, at the end).
    limits: Limits,
}

/// What a finished recording gives the report.
pub(super) struct Recorded {
    /// Every sample when nothing was streamed; the layout only otherwise.
    pub recorder: Recorder,
    /// The streamed flight's summary (already written to `summary.json`).
    pub summary: Option<Summary>,
    pub error: Option<String>,
    /// The verdict of the recorded telemetry (none if the stream failed before the end).
    pub verdict: Option<Verdict>,
}

impl Record {
    /// Samples every `record_dt` s of `sc`'s flight, judged against `limits`; streamed into
    /// `out` if given.
    pub fn new(
        sc: &Scenario,
        record_dt: f64,
        out: Option<&Path>,
        limits: Limits,
    ) -> Result<Record, String> {
        let mut recorder = Recorder::new(sc);
        recorder.dt = record_dt;
        let stream = match out {
            Some(dir) => {
                recorder.samples = Vec::new();
                let s = Streamer::create_open_ended(sc, dir, record_dt, true)
                    .map_err(|e| e.to_string())?;
                Some(s.with_verdict(limits.clone()))
            }
            None => None,
        };
        Ok(Record {
            recorder,
            streaming: stream.is_some(),
            stream,
            last: None,
            mission_start: None,
            error: None,
            limits,
        })
    }

    /// Take one sample; `mission_t0` is when the leaders started, if they did.
    pub fn push(&mut self, s: Sample, mission_t0: Option<f64>) {
        if self.mission_start.is_none() && mission_t0.is_some_and(|t0| s.t >= t0) {
            self.mission_start = Some(s.pos.clone());
        }
        if !self.streaming {
            self.recorder.samples.push(s.clone());
        } else if let Some(Err(e)) = self.stream.as_mut().map(|st| st.tick(&s)) {
            error!("recording stopped, the flight goes on: {e}");
            self.error.get_or_insert(e.to_string());
            self.stream = None;
        }
        self.last = Some(s);
    }

    /// The tracking phase is over (the approach to land starts): the summary's final figures
    /// are those of the newest sample, not of the drones after landing.
    pub fn end_tracking(&mut self) {
        let Some(last) = &self.last else { return };
        if let Some(st) = self.stream.as_mut() {
            st.end_tracking(last);
        } else if !self.streaming && self.recorder.tracking_end.is_none() {
            self.recorder.tracking_end = self.recorder.samples.len().checked_sub(1);
        }
    }

    /// Distance of the closest pair in the newest sample (NaN before the first).
    pub fn closest(&self) -> f64 {
        self.last.as_ref().map_or(f64::NAN, |s| s.closest)
    }

    /// Close the recording: a streamed one writes its summary and plots now.
    pub fn finish(self, leader_of: &[usize]) -> Recorded {
        let mut error = self.error;
        let summary = match (self.stream, &self.last) {
            (Some(st), Some(last)) => st
                .finish(last, leader_of)
                .map_err(|e| error.get_or_insert(e.to_string()))
                .ok(),
            _ => None,
        };
        let verdict = match (self.streaming, &summary) {
            (true, Some(s)) => s.verdict.clone(),
            (true, None) => None,
            (false, _) => Some(verdict::of_samples(self.limits, &self.recorder.samples)),
        };
        Recorded {
            recorder: self.recorder,
            summary,
            error,
            verdict,
        }
    }
}
