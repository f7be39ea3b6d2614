//! The size of a ReSET network a `train` command builds: a preset (`--preset cpu`, the
//! default, sized to train in minutes on two cores; `--preset paper`, the authors' sizes, for
//! GPU users) and an optional TOML file whose fields override the preset's (`--config
//! x.toml`, e.g. `d_model = 128`). The field names are the model config's (`ScoreConfig`,
//! `FlowGeneratorConfig`, `ReductionConfig`, `NaiveConfig`); the trained run's
//! `state.json` holds the full config that was used.

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

/// Which of a network's sizes to start from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum NetPreset {
    /// Sized to train in minutes on two CPU cores (the benchmark's).
    #[default]
    Cpu,
    /// The authors' sizes (DESIGN §1), for GPU users.
    Paper,
}

/// A network's preset and the overrides file, as a training job carries them.
#[derive(Clone, Copy, Debug, Default)]
pub struct NetChoice<'a> {
    pub preset: NetPreset,
    pub config: Option<&'a Path>,
}

impl NetChoice<'_> {
    /// The preset's config (`cpu` or `paper` of the network), with the file's fields over it.
    /// `set_by_data` are the fields the trainer sets from the data (the encoder's channels,
    /// the instructions), which a file may not set; `what` names the network in errors.
    pub fn build<C: Serialize + DeserializeOwned>(
        &self,
        cpu: impl FnOnce() -> C,
        paper: impl FnOnce() -> C,
        what: &str,
        set_by_data: &[&str],
    ) -> Result<C> {
        let preset = match self.preset {
            NetPreset::Cpu => cpu(),
            NetPreset::Paper => paper(),
        };
        match self.config {
            Some(file) => with_overrides(preset, file, what, set_by_data),
            None => Ok(preset),
        }
    }
}

/// `config` with the fields of the TOML file at `file` replaced: each must be one of the
/// config's fields, not one of `set_by_data`, and of its type.
pub fn with_overrides<C: Serialize + DeserializeOwned>(
    config: C,
    file: &Path,
    what: &str,
    set_by_data: &[&str],
) -> Result<C> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("{}: cannot read the {what} config", file.display()))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}: not a TOML table of {what} config fields: {e}",
            file.display()
        )
    })?;
    let mut merged = serde_json::to_value(&config)?;
    let Some(fields) = merged.as_object_mut() else {
        bail!("the {what} config is not a table of fields");
    };
    // The fields a file may set, for the error messages.
    let known = fields
        .keys()
        .filter(|k| !set_by_data.contains(&k.as_str()))
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ");
    for (key, value) in &table {
        if set_by_data.contains(&key.as_str()) {
            bail!(
                "{}: `{key}` is set from the data, not by a config file (the {what}'s settable fields: {})",
                file.display(),
                known
            );
        }
        if !fields.contains_key(key) {
            bail!(
                "{}: `{key}` is not a {what} config field (they are: {})",
                file.display(),
                known
            );
        }
        fields.insert(key.clone(), serde_json::to_value(value)?);
    }
    if let (Some(d), Some(h)) = (
        fields.get("d_model").and_then(|v| v.as_u64()),
        fields.get("n_heads").and_then(|v| v.as_u64()),
    ) {
        if h == 0 || d % h != 0 {
            bail!(
                "{}: d_model {d} is not a multiple of n_heads {h} (each head gets d_model / n_heads channels)",
                file.display()
            );
        }
    }
    serde_json::from_value(merged).map_err(|e| {
        anyhow::anyhow!(
            "{}: a field of the wrong type for the {what} config: {e}",
            file.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_models::score::ScoreConfig;

    fn file(name: &str, text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!(
            "reset-net-config-{}-{name}.toml",
            std::process::id()
        ));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn a_file_overrides_the_presets_fields_and_keeps_the_rest() {
        let p = file("ok", "d_model = 32\nn_heads = 2\n");
        let c = with_overrides(ScoreConfig::cpu(48), &p, "score network", &["channels"]).unwrap();
        assert_eq!(c, ScoreConfig::cpu(48).with_d_model(32).with_n_heads(2));
        let paper = NetChoice {
            preset: NetPreset::Paper,
            config: None,
        }
        .build(
            || ScoreConfig::cpu(48),
            || ScoreConfig::paper(48),
            "score network",
            &[],
        )
        .unwrap();
        assert_eq!(paper, ScoreConfig::paper(48));
    }

    #[test]
    fn bad_files_are_refused_with_the_file_and_the_field_named() {
        let cases = [
            (
                "unknown",
                "d_modle = 32\n",
                "`d_modle` is not a score network config field",
            ),
            ("data", "channels = 3\n", "`channels` is set from the data"),
            ("type", "d_model = \"wide\"\n", "wrong type"),
            (
                "heads",
                "d_model = 30\nn_heads = 4\n",
                "not a multiple of n_heads",
            ),
            ("syntax", "d_model = = 3\n", "not a TOML table"),
        ];
        for (name, text, want) in cases {
            let p = file(name, text);
            let e = with_overrides(ScoreConfig::cpu(48), &p, "score network", &["channels"])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(want) && e.contains(&*p.to_string_lossy()),
                "{name}: {e}"
            );
        }
        let missing = Path::new("/nonexistent/score.toml");
        let e = with_overrides(ScoreConfig::cpu(48), missing, "score network", &[]).unwrap_err();
        assert!(
            format!("{e:#}").contains("/nonexistent/score.toml"),
            "{e:#}"
        );
    }
}
