//! One ONNX network with an NHWC float input, run by onnxruntime.

use std::path::Path;

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;

use super::models::ModelError;

fn ort_err(what: &str) -> impl Fn(ort::Error) -> ModelError + '_ {
    move |e| ModelError::Ort(format!("{what}: {e}"))
}

/// A loaded network and its input buffer.
pub struct Net {
    session: Session,
    /// Input, [1, side, side, 3] RGB in 0..1, row-major.
    pub input: Vec<f32>,
    side: usize,
    outputs: Vec<String>,
}

impl Net {
    /// Loads `path` with `threads` intra-op threads that sleep instead of
    /// spinning when idle (on two cores a spinning pool starves the stages
    /// beside it).
    pub fn load(
        env: &ort::environment::Environment,
        path: &Path,
        side: usize,
        threads: usize,
    ) -> Result<Self, ModelError> {
        let what = path.display().to_string();
        let e = ort_err(&what);
        let session = Session::builder(env)
            .map_err(&e)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|x| e(x.into()))?
            .with_intra_threads(threads.max(1))
            .map_err(|x| e(x.into()))?
            .with_inter_threads(1)
            .map_err(|x| e(x.into()))?
            .with_intra_op_spinning(false)
            .map_err(|x| e(x.into()))?
            .with_inter_op_spinning(false)
            .map_err(|x| e(x.into()))?
            .commit_from_file(path)
            .map_err(&e)?;
        let outputs = session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();
        Ok(Self {
            session,
            input: vec![0.0; side * side * 3],
            side,
            outputs,
        })
    }

    pub fn side(&self) -> usize {
        self.side
    }

    /// The names of the outputs, in the network's order.
    pub fn output_names(&self) -> &[String] {
        &self.outputs
    }

    /// Runs the network on [`Net::input`] and copies each output into the
    /// matching buffer of `outs` (same order as [`Net::output_names`]).
    pub fn run(&mut self, outs: &mut [&mut Vec<f32>]) -> Result<(), ModelError> {
        let e = ort_err("inference");
        let shape = [1usize, self.side, self.side, 3];
        let tensor = TensorRef::from_array_view((shape, &self.input[..])).map_err(&e)?;
        let result = self.session.run(ort::inputs![tensor]).map_err(&e)?;
        for (i, out) in outs.iter_mut().enumerate() {
            let (_, data) = result[i].try_extract_tensor::<f32>().map_err(&e)?;
            out.clear();
            out.extend_from_slice(data);
        }
        Ok(())
    }
}
