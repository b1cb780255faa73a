//! One ONNX network with an NHWC float input, run by onnxruntime, on its
//! own CPU kernels or through OpenVINO.

use std::path::Path;

use ort::ep::ArbitrarilyConfigurableExecutionProvider;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;

use super::models::ModelError;

fn ort_err(what: &str) -> impl Fn(ort::Error) -> ModelError + '_ {
    move |e| ModelError::Ort(format!("{what}: {e}"))
}

/// What runs the networks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// OpenVINO's CPU plugin, through onnxruntime's OpenVINO execution
    /// provider: in bfloat16 on a CPU with AVX-512 BF16 (Intel Sapphire
    /// Rapids and later, AMD Zen 4 and later), about 2.3× faster than `cpu`
    /// there, else in f32.
    Openvino,
    /// onnxruntime's own CPU kernels, f32: the networks' exact float results.
    Cpu,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Openvino => "openvino",
            Backend::Cpu => "cpu",
        }
    }
}

/// The number format a backend computes in on this CPU.
pub fn precision(backend: Backend) -> &'static str {
    match backend {
        Backend::Openvino if has_bf16() => "bf16",
        _ => "f32",
    }
}

fn has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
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
    /// Loads `path` to run on `backend` with `threads` threads that sleep
    /// instead of spinning when idle (on two cores a spinning pool starves
    /// the stages beside it).
    pub fn load(
        env: &ort::environment::Environment,
        path: &Path,
        side: usize,
        threads: usize,
        backend: Backend,
    ) -> Result<Self, ModelError> {
        let what = path.display().to_string();
        let e = ort_err(&what);
        let mut builder = Session::builder(env)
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
            .map_err(|x| e(x.into()))?;
        if backend == Backend::Openvino {
            // One stream on `threads` threads, latency first: one frame at a
            // time is all a tracker can give it. Nodes OpenVINO cannot take
            // would fall back to onnxruntime's kernels; these networks have none.
            let config = format!(
                r#"{{"CPU": {{"INFERENCE_PRECISION_HINT": "{}", "INFERENCE_NUM_THREADS": "{}", "NUM_STREAMS": "1", "PERFORMANCE_HINT": "LATENCY"}}}}"#,
                precision(backend),
                threads.max(1)
            );
            let ep = ort::ep::OpenVINO::default()
                .with_device_type("CPU")
                .with_num_threads(threads.max(1))
                .with_arbitrary_config("load_config", config)
                .build()
                .error_on_failure();
            // A node OpenVINO would not take fails the session instead of
            // running on onnxruntime's kernels unnoticed (every node of these
            // networks runs on OpenVINO). `error_on_failure` above makes a
            // provider library that does not load an error too ("Failed to
            // load provider", which `ModelError::explained` names).
            builder = builder
                .with_execution_providers([ep])
                .map_err(|x| e(x.into()))?
                .with_config_entry("session.disable_cpu_ep_fallback", "1")
                .map_err(|x| e(x.into()))?;
        }
        let session = builder.commit_from_file(path).map_err(&e)?;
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
