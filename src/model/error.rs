use std::path::PathBuf;

/// Every way loading, checking or running a model can fail.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file could not be read or written.
    #[error("cannot access {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The model file is not a usable ONNX protobuf.
    #[error("{path} is not a valid ONNX model: {reason}")]
    NotOnnx {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The sidecar JSON does not parse or misses a field.
    #[error("bad model sidecar {path}")]
    SidecarJson {
        /// The sidecar file.
        path: PathBuf,
        /// The parser's message (line, column, field).
        #[source]
        source: serde_json::Error,
    },
    /// The sidecar's `sha256` is not the ONNX file's.
    #[error("sha256 mismatch for {path}: sidecar says {expected}, file is {actual}")]
    ShaMismatch {
        /// The ONNX file.
        path: PathBuf,
        /// From the sidecar.
        expected: String,
        /// Of the file on disk.
        actual: String,
    },
    /// The sidecar and the ONNX graph disagree on a tensor shape.
    #[error("{what} shape mismatch: sidecar says {sidecar:?}, ONNX graph says {graph:?}")]
    ShapeMismatch {
        /// "input" or "output".
        what: &'static str,
        /// The shape in the sidecar.
        sidecar: Vec<i64>,
        /// The shape in the ONNX graph (-1 for a symbolic dimension).
        graph: Vec<i64>,
    },
    /// A contract field holds a value this runtime does not support.
    #[error("unsupported contract: {field} is {value}, this runtime needs {expected}")]
    Unsupported {
        /// The field, e.g. `input.layout`.
        field: &'static str,
        /// What the sidecar says.
        value: String,
        /// What is supported.
        expected: String,
    },
    /// A network description (`Arch`) that does not fit together.
    #[error("bad architecture: {0}")]
    BadArch(String),
    /// An image or tensor buffer has the wrong size or geometry.
    #[error("bad input: {0}")]
    BadInput(String),
    /// An image file cannot be read or decoded.
    #[error("cannot read image {path}: {reason}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// Weights of the wrong length for TrailNet.
    #[error("bad weights: {0}")]
    BadWeights(String),
    /// The inference engine refused the model or failed running it.
    #[error("inference engine: {0}")]
    Runtime(String),
}

impl ModelError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
