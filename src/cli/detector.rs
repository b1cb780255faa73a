//! `--detector`, `--model`, `--backend`, `--detector-threads`: the choice of static
//! detector, shared by `replay`, `demo`, `mirror`, `run` and `bench`, and
//! `mimic models`, which shows what is installed.

use anyhow::{bail, Result};
use clap::Args;

use mimic::engine::Pipeline;
use mimic::stages::detect::landmarks::models::{self, Install};
use mimic::stages::detect::landmarks::net::precision;
use mimic::stages::detect::landmarks::{Backend, Variant};
use mimic::stages::detect::Detector;
use mimic::stages::StageConfig;

#[derive(Args, Clone, Debug, Default)]
pub struct DetectorArgs {
    /// Static hand detector [default: landmarks when installed, else skin]
    #[arg(long, value_enum)]
    pub detector: Option<Detector>,
    /// Size of the landmark networks [default: full]
    #[arg(long, value_enum)]
    pub model: Option<Variant>,
    /// What runs the landmark networks [default: openvino when installed, else cpu]
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Threads per landmark network [default: 1]
    #[arg(long)]
    pub detector_threads: Option<usize>,
}

impl DetectorArgs {
    /// The detector to run: the one asked for (checked: the models must be
    /// installed, a cascade needs its file), else the default, with one
    /// warning line when the default falls back to skin colour.
    pub fn resolve(&self, has_cascade: bool) -> Result<Detector> {
        let d = match self.detector {
            Some(d) => d,
            None if has_cascade => Detector::Cascade,
            None => {
                let (d, warning) = Detector::default_choice();
                if let Some(w) = warning {
                    eprintln!("mimic: warning: {w}");
                }
                d
            }
        };
        match d {
            Detector::Landmarks => {
                models::check(self.model.unwrap_or_default(), self.backend)?;
            }
            Detector::Cascade if !has_cascade => {
                bail!("--detector cascade needs a cascade file: --cascade FILE.xml")
            }
            _ => {}
        }
        if self.detector_threads == Some(0) {
            bail!("--detector-threads must be at least 1");
        }
        Ok(d)
    }

    /// `--set` lines giving every detect node of `p` the resolved detector.
    /// A node whose file names its detector keeps it unless `--detector`
    /// was given.
    pub fn sets(&self, p: &Pipeline) -> Result<Vec<String>> {
        let mut out = Vec::new();
        for n in &p.nodes {
            let Some(StageConfig::Detect(c)) = n.config.get() else {
                continue;
            };
            let d = match (self.detector, c.detector) {
                (None, Some(file)) => file,
                _ => DetectorArgs {
                    detector: self.detector,
                    model: self.model.or(Some(c.model)),
                    ..self.clone()
                }
                .resolve(c.cascade.is_some())?,
            };
            out.push(format!("{}.detector={:?}", n.id, d.name()));
            if let Some(m) = self.model {
                out.push(format!("{}.model={:?}", n.id, m.name()));
            }
            if let Some(b) = self.backend {
                out.push(format!("{}.backend={:?}", n.id, b.name()));
            }
            if let Some(t) = self.detector_threads {
                out.push(format!("{}.threads={t}", n.id));
            }
        }
        Ok(out)
    }
}

/// `mimic models`: what is installed, where, and whether it is intact.
pub fn cmd_models() -> Result<()> {
    let dir = models::models_dir();
    println!("models directory {}", dir.display());
    let install = match Install::open(&dir) {
        Ok(i) => i,
        Err(e) => bail!("{e}"),
    };
    let mut bad = Vec::new();
    for f in &install.files {
        let path = install.dir.join(&f.name);
        let status = match models::verify_now(&path, f) {
            Ok(()) => "ok".to_string(),
            Err(e) => {
                bad.push(e.to_string());
                "DAMAGED".to_string()
            }
        };
        println!(
            "{:<36} {:>9} bytes  sha256 {}  {status}",
            f.name, f.bytes, f.sha256
        );
        let from = f.provenance();
        if !from.is_empty() {
            println!("{:<36} {from}", "");
        }
    }
    let default = install.default_backend();
    for v in [Variant::Full, Variant::Lite] {
        let ready: Vec<String> = [Backend::Openvino, Backend::Cpu]
            .into_iter()
            .filter(|&b| install.check(v, Some(b)).is_ok())
            .map(|b| {
                let mark = if b == default { ", the default" } else { "" };
                format!("{} ({}{mark})", b.name(), precision(b))
            })
            .collect();
        if ready.is_empty() {
            println!("landmarks ({})   not usable", v.name());
        } else {
            println!("landmarks ({})   ready on {}", v.name(), ready.join(", "));
        }
    }
    if let Some(first) = bad.first() {
        bail!("{first}");
    }
    Ok(())
}
