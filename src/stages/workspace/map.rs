//! Image → arm: the paper's stage 5 for a recorded path ([`scale_path`]:
//! fit the path's bounding box into the inscribed rectangle, then shrink
//! until every point is in reach) and the fixed map of a whole camera frame
//! for live mirroring ([`frame_map`]).

use crate::arm::kinematics::TwoLink;
use crate::stages::workspace::{
    Rect, Workspace, WorkspaceError, MAX_ASPECT, MAX_SHRINK_STEPS, SHRINK_STEP,
};

/// Image → arm mapping: uniform scale, image y (down) flipped to arm y (up),
/// `img_center` mapped to `arm_center`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageToArm {
    pub scale_m_per_px: f64,
    pub img_center: [f64; 2],
    pub arm_center: [f64; 2],
}

impl ImageToArm {
    pub fn apply(&self, p_px: [f64; 2]) -> [f64; 2] {
        let s = self.scale_m_per_px;
        [
            self.arm_center[0] + s * (p_px[0] - self.img_center[0]),
            self.arm_center[1] - s * (p_px[1] - self.img_center[1]),
        ]
    }

    /// Inverse of [`apply`](Self::apply) (for a non-zero scale).
    pub fn invert(&self, p_m: [f64; 2]) -> [f64; 2] {
        let s = self.scale_m_per_px;
        [
            self.img_center[0] + (p_m[0] - self.arm_center[0]) / s,
            self.img_center[1] - (p_m[1] - self.arm_center[1]) / s,
        ]
    }
}

/// The result of [`scale_path`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathScaling {
    /// The final mapping; every path point maps into reach.
    pub map: ImageToArm,
    /// The inscribed rectangle the path's bounding box was fitted into.
    pub rect: Rect,
    /// Shrink steps applied after the fit (0 when the fit was reachable).
    pub iterations: usize,
    /// Total factor of the shrink, `SHRINK_STEP^iterations`.
    pub shrink: f64,
}

/// Paper stage 5: fits the path's bounding box, aspect kept and centred,
/// into the workspace's inscribed rectangle of (about) the same aspect, then
/// shrinks the scale about the rectangle centre by [`SHRINK_STEP`] until
/// every point is reachable by `arm` (at most [`MAX_SHRINK_STEPS`] steps).
///
/// The inscribed rectangle is already fully reachable, so the shrink only
/// acts when `arm` is not the workspace's own arm or at boundary rounding.
/// Degenerate extents count as one pixel (a detection is at least a pixel):
/// a single point lands at the rectangle centre, a straight line is scaled
/// by its length. Aspects beyond [`MAX_ASPECT`] use the clamped rectangle.
pub fn scale_path(
    path_px: &[[f64; 2]],
    ws: &Workspace,
    arm: &TwoLink,
) -> Result<PathScaling, WorkspaceError> {
    let first = path_px.first().ok_or(WorkspaceError::EmptyPath)?;
    let (mut lo, mut hi) = (*first, *first);
    for (index, p) in path_px.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(WorkspaceError::NonFinitePoint {
                index,
                x_px: p[0],
                y_px: p[1],
            });
        }
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let w = (hi[0] - lo[0]).max(1.0);
    let h = (hi[1] - lo[1]).max(1.0);
    let aspect = (w / h).clamp(1.0 / MAX_ASPECT, MAX_ASPECT);
    let rect = ws.inscribed_rect(aspect)?;
    let scale0 = (rect.width() / w).min(rect.height() / h);
    let img_center = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let arm_center = rect.center();
    let mut failing = (0, [0.0, 0.0]);
    for iterations in 0..=MAX_SHRINK_STEPS {
        let shrink = SHRINK_STEP.powi(iterations as i32);
        let map = ImageToArm {
            scale_m_per_px: scale0 * shrink,
            img_center,
            arm_center,
        };
        let bad = path_px
            .iter()
            .map(|&p| map.apply(p))
            .enumerate()
            .find(|&(_, q)| !arm.reachable(q));
        match bad {
            None => {
                return Ok(PathScaling {
                    map,
                    rect,
                    iterations,
                    shrink,
                })
            }
            Some(b) => failing = b,
        }
    }
    Err(WorkspaceError::NoReachableScaling {
        steps: MAX_SHRINK_STEPS,
        shrink: SHRINK_STEP.powi(MAX_SHRINK_STEPS as i32),
        index: failing.0,
        x_m: failing.1[0],
        y_m: failing.1[1],
    })
}

/// For live mirroring: maps the whole `width × height` frame (pixel
/// coordinates 0..width, 0..height) onto the largest frame-shaped rectangle
/// in the workspace, so every pixel lands in reach.
pub fn frame_map(width: u32, height: u32, ws: &Workspace) -> Result<ImageToArm, WorkspaceError> {
    if width == 0 || height == 0 {
        return Err(WorkspaceError::InvalidFrame { width, height });
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let rect = ws.inscribed_rect(w / h)?;
    Ok(ImageToArm {
        scale_m_per_px: (rect.width() / w).min(rect.height() / h),
        img_center: [0.5 * w, 0.5 * h],
        arm_center: rect.center(),
    })
}
