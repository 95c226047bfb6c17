//! The grid of a sweep: `--grid SECTION.KEY=V1,V2,...` parsed, checked and multiplied out into
//! its points (one `--set` list each).

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// One `--grid`: a setting's key and the values it takes, as written.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(super) struct Axis {
    /// `section.key[.key...]`, as `--set` takes it.
    pub(super) key: String,
    /// The values, each read as `--set` reads one (TOML; a bare word is a string).
    pub(super) values: Vec<String>,
}

/// Splits `list` at the commas outside brackets, braces and quotes (so a TOML array or a
/// quoted string with a comma stays one value).
fn split_values(list: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth, mut quote) = (Vec::new(), String::new(), 0i32, None);
    for c in list.chars() {
        match (c, quote) {
            (q, Some(open)) if q == open => quote = None,
            (_, Some(_)) => {}
            ('"' | '\'', None) => quote = Some(c),
            ('[' | '{', None) => depth += 1,
            (']' | '}', None) => depth -= 1,
            (',', None) if depth == 0 => {
                out.push(std::mem::take(&mut cur).trim().to_owned());
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    out.push(cur.trim().to_owned());
    out
}

impl Axis {
    /// Parses `section.key=v1,v2,...`: a key `--set` can parse, at least one value, no empty
    /// value and no value twice.
    pub(super) fn parse(raw: &str) -> Result<Axis> {
        let Some((key, list)) = raw.split_once('=') else {
            bail!(
                "--grid {raw}: expected SECTION.KEY=V1,V2,... (no '='), e.g. \
                 --grid train.lr_actor=1e-4,3e-4"
            );
        };
        let key = key.trim();
        if list.trim().is_empty() {
            bail!("--grid {raw}: the value list of {key} is empty; give one or more values");
        }
        let values = split_values(list);
        if let Some(k) = values.iter().position(String::is_empty) {
            bail!(
                "--grid {raw}: value {} of {key} is empty (two commas in a row, or one at an end)",
                k + 1
            );
        }
        for (k, v) in values.iter().enumerate() {
            if values[..k].contains(v) {
                bail!("--grid {raw}: {key} takes {v} twice");
            }
        }
        let setting = maca_learner::config::Setting::parse(&format!("{key}={}", values[0]))
            .map_err(|e| anyhow::anyhow!("--grid {raw}: {e}"))?;
        Ok(Axis {
            key: format!("{}.{}", setting.section, setting.path.join(".")),
            values,
        })
    }
}

/// Every `--grid`, parsed; refuses a key given twice, one also given by `--set`, and
/// `train.seed` (what `--seeds` is for).
pub(super) fn parse_axes(grids: &[String], set: &[String]) -> Result<Vec<Axis>> {
    if grids.is_empty() {
        bail!("no --grid: name at least one, e.g. --grid train.lr_actor=1e-4,3e-4");
    }
    let mut axes: Vec<Axis> = Vec::new();
    for raw in grids {
        let axis = Axis::parse(raw)?;
        if axes.iter().any(|a| a.key == axis.key) {
            bail!(
                "--grid {raw}: the key {} is in two --grid flags; give all its values in one",
                axis.key
            );
        }
        if axis.key == "train.seed" {
            bail!("--grid {raw}: the seeds are --seeds, not a grid (--seeds 0,1,2)");
        }
        axes.push(axis);
    }
    for raw in set {
        let s = maca_learner::config::Setting::parse(raw)?;
        let key = format!("{}.{}", s.section, s.path.join("."));
        if key == "train.seed" {
            bail!("--set {raw}: the seeds are --seeds (--seeds 0,1,2)");
        }
        if axes.iter().any(|a| a.key == key) {
            bail!("--set {raw}: {key} is also a --grid; give it in one of the two");
        }
    }
    Ok(axes)
}

/// One point of the grid: a value per axis.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub(super) struct Point {
    /// `(key, value)` per axis, in the order of the `--grid` flags.
    pub(super) values: Vec<(String, String)>,
}

impl Point {
    /// The point's `--set` entries.
    pub(super) fn sets(&self) -> Vec<String> {
        self.values
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect()
    }

    /// `lr_actor=1e-4 batch=32`: the keys without `train.`, as the table shows them.
    pub(super) fn label(&self) -> String {
        self.values
            .iter()
            .map(|(k, v)| format!("{}={v}", k.strip_prefix("train.").unwrap_or(k)))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// The point's folder name: its index and label, with characters other than letters,
    /// digits, `.`, `=`, `+` and `-` as `_` (the index keeps two points apart whose labels
    /// differ only there).
    pub(super) fn dir_name(&self, index: usize) -> String {
        let safe: String = self
            .label()
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || ".=+-".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .take(100)
            .collect();
        format!("{index:02}_{safe}")
    }
}

/// The Cartesian product of the axes, the last axis varying fastest.
pub(super) fn points(axes: &[Axis]) -> Vec<Point> {
    let mut out = vec![Point { values: Vec::new() }];
    for axis in axes {
        out = out
            .iter()
            .flat_map(|p| {
                axis.values.iter().map(move |v| {
                    let mut values = p.values.clone();
                    values.push((axis.key.clone(), v.clone()));
                    Point { values }
                })
            })
            .collect();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(r: Result<Vec<Axis>>) -> String {
        format!("{:#}", r.err().unwrap())
    }

    /// Two grids of two values: four points in order, each a `--set` list.
    #[test]
    fn the_product_has_every_combination_in_order() {
        let grids = [
            "train.lr_actor=1e-4, 3e-4".to_owned(),
            "train.batch=32,64".to_owned(),
        ];
        let axes = parse_axes(&grids, &[]).unwrap();
        assert_eq!(axes[0].values, ["1e-4", "3e-4"]);
        let p = points(&axes);
        assert_eq!(p.len(), 4);
        assert_eq!(p[0].sets(), ["train.lr_actor=1e-4", "train.batch=32"]);
        assert_eq!(p[1].sets(), ["train.lr_actor=1e-4", "train.batch=64"]);
        assert_eq!(p[3].sets(), ["train.lr_actor=3e-4", "train.batch=64"]);
        assert_eq!(p[1].label(), "lr_actor=1e-4 batch=64");
        assert_eq!(p[1].dir_name(1), "01_lr_actor=1e-4_batch=64");
    }

    /// A comma inside brackets or quotes does not split a value.
    #[test]
    fn arrays_and_quoted_strings_stay_one_value() {
        let a = Axis::parse("train.hidden=[64,64], [128, 128],\"a,b\"").unwrap();
        assert_eq!(a.values, ["[64,64]", "[128, 128]", "\"a,b\""]);
    }

    /// Bad grids are refused with a message naming the problem.
    #[test]
    fn bad_grids_are_refused_by_name() {
        let g = |s: &[&str]| s.iter().map(|x| (*x).to_owned()).collect::<Vec<_>>();
        let e = err(parse_axes(&g(&["train.batch"]), &[]));
        assert!(e.contains("no '='") && e.contains("train.batch"), "{e}");
        let e = err(parse_axes(&g(&["train.batch="]), &[]));
        assert!(e.contains("value list of train.batch is empty"), "{e}");
        let e = err(parse_axes(&g(&["train.batch=32,,64"]), &[]));
        assert!(e.contains("value 2 of train.batch is empty"), "{e}");
        let e = err(parse_axes(&g(&["train.batch=32,32"]), &[]));
        assert!(e.contains("takes 32 twice"), "{e}");
        let e = err(parse_axes(&g(&["train.batch=32", "train.batch=64"]), &[]));
        assert!(e.contains("train.batch is in two --grid"), "{e}");
        let e = err(parse_axes(&g(&["lr_actor=1e-4"]), &[]));
        assert!(e.contains("SECTION.KEY"), "{e}");
        let e = err(parse_axes(&g(&["model.lr=1"]), &[]));
        assert!(e.contains("unknown section 'model'"), "{e}");
        let e = err(parse_axes(&g(&["train.seed=1,2"]), &[]));
        assert!(e.contains("--seeds"), "{e}");
        let e = err(parse_axes(&g(&["train.batch=32"]), &g(&["train.batch=16"])));
        assert!(e.contains("also a --grid"), "{e}");
        let e = err(parse_axes(&[], &[]));
        assert!(e.contains("no --grid"), "{e}");
    }
}
