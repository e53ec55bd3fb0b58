//! What a flight leaves behind, shared by the simulator, the MAVLink service, the sweep and the
//! benchmark: the [`Scenario`] a flight is built from, its [`Sample`]s, the online
//! [`summary`], the exact [`closest`] pair, the [`output`] files, the [`stream`]ing writer of
//! large flights, the PNG [`plot`]s, the drones' [`names`] in all of them, and the [`verdict`] (pass or
//! fail, and why).

pub mod closest;
pub mod names;
pub mod output;
pub mod plot;
pub mod recorder;
pub mod scenario;
pub mod stream;
pub mod summary;
pub mod verdict;

pub use recorder::{rpy_deg, Recorder, Sample};
pub use scenario::{Scenario, ScenarioError};
pub use summary::{RowsByClass, Summary, SummaryAcc, SummaryHead};
pub use verdict::{Limits, Verdict, VerdictAcc};
