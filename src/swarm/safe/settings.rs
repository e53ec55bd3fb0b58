//! The `[collision]` and `[envelope]` sections as [`SafeSettings`], with errors that name the
//! file and the field, and the helpers the sections' own parsers share.

use std::path::PathBuf;

use serde::de::DeserializeOwned;

use crate::config::{Config, RawGains};
use crate::ggplc::Baumgarte;
use crate::swarm::collision::{self, CollisionModel, CollisionSettings};
use crate::swarm::envelope::EnvelopeSettings;

/// Errors of `[collision]` and `[envelope]`; every one names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum SafeConfigError {
    #[error("{file}: [{section}]: {message}")]
    Parse {
        file: PathBuf,
        section: String,
        message: String,
    },
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        file: PathBuf,
        field: String,
        message: String,
    },
}

/// Deserialize one raw section with its serde type (unknown keys are errors).
pub(crate) fn section<T: DeserializeOwned>(
    c: &Config,
    name: &str,
    v: &toml::Value,
) -> Result<T, SafeConfigError> {
    v.clone()
        .try_into()
        .map_err(|e: toml::de::Error| SafeConfigError::Parse {
            file: c.file.clone(),
            section: name.into(),
            message: e.message().trim().to_string(),
        })
}

/// Baumgarte gains from a `{ beta = [...] }` or `{ omega = [...], zeta = [...] }` table.
pub(crate) fn gains_from_raw(
    c: &Config,
    field: &str,
    g: &RawGains,
) -> Result<Baumgarte, SafeConfigError> {
    let err = |message: String| SafeConfigError::Invalid {
        file: c.file.clone(),
        field: field.into(),
        message,
    };
    let all_pos = |v: &[f64]| v.iter().all(|x| x.is_finite() && *x > 0.0);
    match (g.beta, g.omega, g.zeta) {
        (Some(b), None, None) if all_pos(&b) => Ok(Baumgarte::from_beta(b)),
        (None, Some(w), Some(z)) if all_pos(&w) && all_pos(&z) => {
            Ok(Baumgarte::from_pairs(w, z))
        }
        _ => Err(err(
            "give positive `beta = [b0, b1, b2, b3]` or positive `omega = [w1, w2]` and `zeta = [z1, z2]`"
                .into(),
        )),
    }
}

/// Everything safe mode adds to [`LawSettings`](crate::swarm::LawSettings).
#[derive(Debug, Clone, PartialEq)]
pub struct SafeSettings {
    pub collision: CollisionSettings,
    pub envelope: Option<EnvelopeSettings>,
}

impl SafeSettings {
    /// `None` means paper mode (see [`crate::swarm::safe`]).
    pub fn from_config(c: &Config) -> Result<Option<SafeSettings>, SafeConfigError> {
        let collision = CollisionSettings::from_config(c)?;
        let envelope = EnvelopeSettings::from_config(c)?;
        let collision = match (collision, &envelope) {
            (Some(col), _) if col.model == CollisionModel::Sphere => col,
            (col, Some(_)) => {
                // Cuboid rows with an envelope: the paper's rows, the given (or equal) priority.
                let r_min = c.control.r.iter().copied().fold(f64::INFINITY, f64::min);
                col.unwrap_or(CollisionSettings {
                    model: CollisionModel::PaperCuboid,
                    d_safe: r_min,
                    d_act: 1.5 * r_min,
                    braking_time: Some(0.0),
                    priority: 1.0,
                    gains: Baumgarte::from_gains(&c.control.collision),
                    max_snap: collision::DEFAULT_MAX_SNAP,
                    contact_hysteresis: collision::DEFAULT_CONTACT_HYSTERESIS,
                    release_pulling: true,
                    max_solves: collision::DEFAULT_MAX_SOLVES,
                    sidestep: None,
                })
            }
            (_, None) => return Ok(None),
        };
        if let (CollisionModel::Sphere, Some(env)) = (collision.model, &envelope) {
            crate::swarm::feasibility::check_plans(
                c,
                &collision.gains,
                collision.d_safe,
                collision.max_snap,
                env,
            )?;
        }
        Ok(Some(SafeSettings {
            collision,
            envelope,
        }))
    }
}
