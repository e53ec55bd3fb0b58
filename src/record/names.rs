//! One naming of the drones in every output: the config's vehicle names (`[[vehicle]] name`,
//! default `drone1`, `drone2`, … in config order), in the CSV columns, `summary.json`, the plots'
//! legends and the logs.
//!
//! A name goes into a CSV header as a column suffix (`x_drone1`), so [`column_names`] makes each
//! one safe there and unique: characters other than letters, digits, `-`, `_` and `.` become `_`,
//! and a name already taken gets `#` and its 1-based place in the config (`drone1#3`).

use std::collections::HashSet;

/// `name` with every character outside `[A-Za-z0-9_.-]` replaced by `_` (empty: `_`).
fn safe(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "_".into()
    } else {
        s
    }
}

/// The column names of the drones `names` (config order): safe in a CSV header, unique.
pub fn column_names(names: &[String]) -> Vec<String> {
    let mut taken = HashSet::new();
    names
        .iter()
        .enumerate()
        .map(|(k, n)| {
            let mut s = safe(n);
            if !taken.insert(s.clone()) {
                s = format!("{s}#{}", k + 1);
                taken.insert(s.clone());
            }
            s
        })
        .collect()
}

/// The config's default names for `n` drones: `drone1` … `droneN`.
pub fn default_names(n: usize) -> Vec<String> {
    (1..=n).map(|k| format!("drone{k}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_kept_made_safe_and_unique() {
        let names: Vec<String> = ["drone1", "east, 2", "drone1", "", "ok.b-c_d"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            column_names(&names),
            ["drone1", "east__2", "drone1#3", "_", "ok.b-c_d"]
        );
        assert_eq!(default_names(2), ["drone1", "drone2"]);
    }
}
