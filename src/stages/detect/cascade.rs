//! The optional static detector of the paper: a Viola-Jones cascade.
//!
//! OpenCV's `CascadeClassifier` loads a user-given XML in either the old
//! (`haartraining`) or the new (`traincascade`) format. It runs on the small
//! grey working image: a cascade on full frames costs tens of milliseconds per
//! frame on this class of machine, far beyond a real-time budget, while the
//! hand in a demonstration is large enough to survive the downscale.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Rect, Size, Vector};
use opencv::objdetect::CascadeClassifier;
use opencv::prelude::*;

use super::DetectError;

/// One cascade hit, in working-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CascadeHit {
    pub x: f64,
    pub y: f64,
    pub radius: f64,
}

/// A loaded cascade with its search parameters.
pub struct CascadeDetector {
    classifier: CascadeClassifier,
    path: PathBuf,
    pub scale_factor: f64,
    pub min_neighbors: i32,
    /// Smallest object searched, as a fraction of the working image's height.
    pub min_size_frac: f64,
    hits: Vector<Rect>,
    out: Vec<CascadeHit>,
}

impl CascadeDetector {
    /// Loads `path`; a missing, unreadable or malformed file is an error that names it.
    pub fn load(path: &Path) -> Result<Self, DetectError> {
        let bad = |reason: &str| DetectError::Cascade {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        };
        if !path.is_file() {
            return Err(bad("no such file"));
        }
        std::fs::File::open(path).map_err(|e| bad(&e.to_string()))?;
        // OpenCV throws on some malformed XML and returns an empty classifier on others.
        let classifier = CascadeClassifier::new(path.as_os_str()).map_err(|e| bad(&e.message))?;
        if classifier.empty().unwrap_or(true) {
            return Err(bad("not an OpenCV cascade (old or new XML format)"));
        }
        Ok(Self {
            classifier,
            path: path.to_path_buf(),
            scale_factor: 1.1,
            min_neighbors: 3,
            min_size_frac: 0.08,
            hits: Vector::new(),
            out: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Runs the cascade on a grey working image.
    pub fn detect(&mut self, grey: &Mat) -> Result<&[CascadeHit], DetectError> {
        let min = ((grey.rows() as f64 * self.min_size_frac).round() as i32).max(8);
        self.classifier
            .detect_multi_scale(
                grey,
                &mut self.hits,
                self.scale_factor,
                self.min_neighbors,
                0,
                Size::new(min, min),
                Size::new(0, 0),
            )
            .map_err(|e| DetectError::OpenCv("cascade: detect", e))?;
        self.out.clear();
        self.out.extend(self.hits.iter().map(|r| CascadeHit {
            x: r.x as f64 + r.width as f64 / 2.0,
            y: r.y as f64 + r.height as f64 / 2.0,
            radius: r.width.min(r.height) as f64 / 2.0,
        }));
        Ok(&self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_malformed_cascades_are_named() {
        let err = CascadeDetector::load(Path::new("/nonexistent/hand.xml"))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("/nonexistent/hand.xml") && err.contains("no such file"),
            "{err}"
        );

        let dir = std::env::temp_dir().join(format!("mimic-cascade-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.xml");
        std::fs::write(
            &p,
            "<?xml version=\"1.0\"?>\n<opencv_storage></opencv_storage>\n",
        )
        .unwrap();
        crate::stages::source::file::quiet_opencv_logs();
        let err = CascadeDetector::load(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        std::fs::remove_dir_all(&dir).ok();
        assert!(err.contains("bad.xml") && err.contains("cascade"), "{err}");
    }
}
