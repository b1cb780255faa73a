//! Stage 1: the demonstration's frames — a camera, a video file, the
//! synthetic renderer — and recording them.

pub mod camera;
pub mod file;
pub mod node;
pub mod paced;
pub mod record;
pub mod record_node;
