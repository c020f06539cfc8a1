//! `--set key=value` overrides of a TOML recipe (SPEC §6: every field can be overridden from the command
//! line). Keys are dotted paths into tables (`optim.lr`), created when missing; values are read as TOML
//! (`1e-4`, `true`, `[1, 2]`, `"text"`), and anything that is not valid TOML is taken as a string, so
//! `--set out=runs/a` works without quotes.
//!
//! ```
//! use bridgevla_train::overrides::apply_overrides;
//! let mut t: toml::Table = toml::from_str("[optim]\nlr = 1e-3\n").unwrap();
//! apply_overrides(&mut t, &["optim.lr=5e-4".into(), "binding.include=0".into(), "out=runs/x".into()]).unwrap();
//! assert_eq!(t["optim"]["lr"].as_float(), Some(5e-4));
//! assert_eq!(t["binding"]["include"].as_integer(), Some(0));
//! assert_eq!(t["out"].as_str(), Some("runs/x"));
//! ```

use toml::{Table, Value};

/// Applies every `key=value` in order; the error names the override that failed.
pub fn apply_overrides(table: &mut Table, overrides: &[String]) -> Result<(), String> {
    for o in overrides {
        let (key, raw) = o
            .split_once('=')
            .ok_or_else(|| format!("--set {o:?}: expected key=value"))?;
        let key = key.trim();
        let parts: Vec<&str> = key.split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(format!("--set {o:?}: empty key segment"));
        }
        let value = parse_value(raw.trim());
        let mut cur = &mut *table;
        for (i, part) in parts[..parts.len() - 1].iter().enumerate() {
            let entry = cur
                .entry(part.to_string())
                .or_insert_with(|| Value::Table(Table::new()));
            cur = entry
                .as_table_mut()
                .ok_or_else(|| format!("--set {o:?}: {} is not a table", parts[..=i].join(".")))?;
        }
        cur.insert(parts[parts.len() - 1].to_string(), value);
    }
    Ok(())
}

fn parse_value(raw: &str) -> Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| Value::String(raw.into())),
        Err(_) => Value::String(raw.into()),
    }
}
