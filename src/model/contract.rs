//! The model contract: an ONNX file plus a JSON sidecar with the same stem
//! (`yaw.onnx` + `yaw.json`) that says what goes in, what comes out and where it came from.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::arch::{Arch, HeadingMap, InputGeometry};
use super::{onnx, ModelError, INPUT_SHAPE, OUTPUT_SHAPE};

/// The `format` value of every sidecar.
pub const FORMAT: &str = "tello-yaw-model";
/// The sidecar version this code writes and reads.
pub const VERSION: u32 = 1;
/// The horizontal FOV of the training views (the paper: square 90° planar views).
pub const PAPER_VIEW_FOV_DEG: f64 = 90.0;

/// How the network input is laid out and normalised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSpec {
    /// Always `[1, 3, 101, 101]`.
    pub shape: Vec<i64>,
    /// Always `"NCHW"`.
    pub layout: String,
    /// Always `"RGB"`.
    pub channel_order: String,
    /// `x / divisor - offset` on 0..=255 pixel values.
    pub normalisation: Normalisation,
}

/// `value = x / divisor - offset`, with `x` the 0..=255 pixel value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// 127.5 for the paper.
    pub divisor: f32,
    /// 1.0 for the paper (so the input lies in [-1, 1]).
    pub offset: f32,
}

impl Default for Normalisation {
    fn default() -> Self {
        Self::PAPER
    }
}

impl Normalisation {
    /// The paper's `x / 127.5 - 1`, mapping 0..=255 onto [-1, 1].
    pub const PAPER: Self = Self {
        divisor: 127.5,
        offset: 1.0,
    };

    /// Normalise one raw value (0..=255, possibly fractional after resampling).
    #[inline]
    pub fn apply(&self, x: f32) -> f32 {
        x / self.divisor - self.offset
    }
}

/// What the output means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSpec {
    /// Always `[1, 1]`.
    pub shape: Vec<i64>,
    /// `[-1, 1]`: the head ends in tanh.
    pub range: [f32; 2],
    /// `degrees = degrees_offset + degrees_scale * y` (90 and 60 for the paper).
    pub degrees_offset: f64,
    /// See `degrees_offset`.
    pub degrees_scale: f64,
    /// Human-readable meaning of the value.
    pub meaning: String,
}

/// Where the weights came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// Training data (directory, dataset name, or "none").
    pub data: Option<String>,
    /// Training recipe (optimiser, epochs, variant).
    pub recipe: Option<String>,
    /// RNG seed of the initialisation or of training.
    pub seed: Option<u64>,
    /// Commit of the code that produced the file.
    pub commit: Option<String>,
    /// When the file was produced (free text, ISO 8601 preferred).
    pub created: Option<String>,
}

/// The JSON sidecar (`<stem>.json`) next to an ONNX file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelContract {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// The input tensor.
    pub input: InputSpec,
    /// The output tensor.
    pub output: OutputSpec,
    /// Horizontal FOV of the views the model was trained on (90° for the paper).
    pub view_fov_deg: f64,
    /// Whether the weights were trained. `false` means the output is noise.
    pub trained: bool,
    /// The network: a full [`Arch`] description, or (sidecars written before it) a variant
    /// name such as `trailnet-leaky0.05`, read as that TrailNet preset at the crop
    /// `view_fov_deg` names.
    #[serde(default)]
    pub architecture: Option<ArchitectureField>,
    /// Where the weights came from.
    #[serde(default)]
    pub provenance: Provenance,
    /// Evaluation metrics (name -> value), e.g. `rmse_deg`.
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
    /// Trained on view sets: how far along the route their labels' visible target lay, cm
    /// (`sim-eval` labels its collected views and steers its oracles with the same range).
    /// Absent in sidecars written before it (150 cm then,
    /// [`crate::viewset::LEGACY_TARGET_RANGE_CM`]) and for models not trained on view sets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_target_range_cm: Option<f32>,
    /// Hex sha256 of the ONNX file.
    pub sha256: String,
    /// A warning shown by `model check` (e.g. for untrained models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

/// The sidecar's `architecture`: a description, or the name older sidecars hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ArchitectureField {
    /// The whole network.
    Described(Box<Arch>),
    /// A TrailNet variant name (sidecars written before `Arch`).
    Named(String),
}

impl ModelContract {
    /// The contract of a network described by `arch`: input and output shapes, the heading
    /// map's degrees and FOV follow from it.
    pub fn for_arch(arch: &Arch, sha256: impl Into<String>) -> Self {
        let mut c = Self::paper_defaults(sha256);
        c.input.shape = arch.input_shape().iter().map(|&d| d as i64).collect();
        c.output.shape = arch.output_shape().iter().map(|&d| d as i64).collect();
        let (lo, hi) = arch.heading_map().heading_range();
        c.output.degrees_scale = (hi - lo) / 2.0;
        c.output.range = match arch.head {
            super::arch::Head::Regression { .. } => [-1.0, 1.0],
            _ => [0.0, 1.0],
        };
        c.output.meaning = match arch.head {
            super::arch::Head::Regression { .. } => c.output.meaning.clone(),
            super::arch::Head::Class3 { .. } => {
                "softmax over heading classes: t < 90 - beta, straight, t > 90 + beta; yaw error \
                 = 90 - t"
                    .into()
            }
            super::arch::Head::Bins { .. } => {
                "softmax over heading bins: bin i at bearing -range + 2 range i/(n-1) (+ = \
                 right), heading t = 90 - bearing; yaw error = 90 - t"
                    .into()
            }
        };
        c.view_fov_deg = arch.input.view_fov_deg;
        c.architecture = Some(ArchitectureField::Described(Box::new(arch.clone())));
        c
    }

    /// The network this contract describes. Older sidecars name a TrailNet variant: it reads
    /// as that preset at the 101x101 crop `view_fov_deg` names, with the output's degrees.
    pub fn arch(&self) -> Result<Arch, ModelError> {
        let legacy = |name: &str| -> Result<Arch, ModelError> {
            let v = name.strip_prefix("trailnet-").unwrap_or(name);
            let mut a = Arch::paper(v, InputGeometry::legacy(self.view_fov_deg))?;
            if let super::arch::Head::Regression { range_deg } = &mut a.head {
                *range_deg = self.output.degrees_scale;
            }
            Ok(a)
        };
        match &self.architecture {
            Some(ArchitectureField::Described(a)) => Ok((**a).clone()),
            Some(ArchitectureField::Named(n)) => legacy(n),
            None => legacy("leaky0.05"),
        }
    }

    /// The heading map of this contract's head.
    pub fn heading_map(&self) -> Result<HeadingMap, ModelError> {
        Ok(self.arch()?.heading_map())
    }

    /// The paper's contract for an ONNX file of the given hash, untrained and without provenance.
    pub fn paper_defaults(sha256: impl Into<String>) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION,
            input: InputSpec {
                shape: INPUT_SHAPE.iter().map(|&d| d as i64).collect(),
                layout: "NCHW".into(),
                channel_order: "RGB".into(),
                normalisation: Normalisation::PAPER,
            },
            output: OutputSpec {
                shape: OUTPUT_SHAPE.iter().map(|&d| d as i64).collect(),
                range: [-1.0, 1.0],
                degrees_offset: 90.0,
                degrees_scale: 60.0,
                meaning:
                    "heading t = 90 + 60*y degrees; yaw error = 90 - t; t < 90 (y < 0): the way \
                          out is right of the image centre, turn clockwise"
                        .into(),
            },
            view_fov_deg: PAPER_VIEW_FOV_DEG,
            trained: false,
            architecture: None,
            provenance: Provenance::default(),
            metrics: BTreeMap::new(),
            label_target_range_cm: None,
            sha256: sha256.into(),
            warning: None,
        }
    }

    /// Parses and checks a sidecar's text (what [`load`] does with the file next to the model).
    pub fn from_json(path: &Path, text: &str) -> Result<Self, ModelError> {
        let c: ModelContract = serde_json::from_str(text).map_err(|e| ModelError::SidecarJson {
            path: path.into(),
            source: e,
        })?;
        c.validate_fields()?;
        Ok(c)
    }

    /// Checks the fields this runtime depends on (format, version, layout, normalisation...).
    pub fn validate_fields(&self) -> Result<(), ModelError> {
        let unsupported = |field: &'static str, value: String, expected: &str| {
            Err(ModelError::Unsupported {
                field,
                value,
                expected: expected.into(),
            })
        };
        if self.format != FORMAT {
            return unsupported("format", self.format.clone(), FORMAT);
        }
        if self.version != VERSION {
            return unsupported("version", self.version.to_string(), &VERSION.to_string());
        }
        let arch = self.arch()?;
        arch.validate()?;
        if let super::arch::Head::Regression { .. } = arch.head {
            if (self.output.degrees_offset - 90.0).abs() > 1e-9 {
                return unsupported(
                    "output.degrees_offset",
                    self.output.degrees_offset.to_string(),
                    "90",
                );
            }
        }
        let want_in: Vec<i64> = arch.input_shape().iter().map(|&d| d as i64).collect();
        if self.input.shape != want_in {
            return unsupported(
                "input.shape",
                format!("{:?}", self.input.shape),
                &format!("{want_in:?} (the architecture's input)"),
            );
        }
        if !self.input.layout.eq_ignore_ascii_case("NCHW") {
            return unsupported("input.layout", self.input.layout.clone(), "NCHW");
        }
        if !self.input.channel_order.eq_ignore_ascii_case("RGB") {
            return unsupported(
                "input.channel_order",
                self.input.channel_order.clone(),
                "RGB",
            );
        }
        let n = self.input.normalisation;
        if !(n.divisor.is_finite() && n.divisor > 0.0 && n.offset.is_finite()) {
            return unsupported(
                "input.normalisation",
                format!("divisor {} offset {}", n.divisor, n.offset),
                "a finite positive divisor and a finite offset",
            );
        }
        let want_out: Vec<i64> = arch.output_shape().iter().map(|&d| d as i64).collect();
        if self.output.shape != want_out {
            return unsupported(
                "output.shape",
                format!("{:?}", self.output.shape),
                &format!("{want_out:?} (the architecture's head)"),
            );
        }
        if !(self.output.degrees_offset.is_finite() && self.output.degrees_scale.is_finite()) {
            return unsupported(
                "output.degrees_offset/degrees_scale",
                format!(
                    "{} / {}",
                    self.output.degrees_offset, self.output.degrees_scale
                ),
                "finite numbers",
            );
        }
        if !(self.view_fov_deg.is_finite() && self.view_fov_deg > 0.0 && self.view_fov_deg < 180.0)
        {
            return unsupported(
                "view_fov_deg",
                self.view_fov_deg.to_string(),
                "0 < fov < 180",
            );
        }
        Ok(())
    }

    /// Writes the sidecar as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), ModelError> {
        let mut text = serde_json::to_string_pretty(self).map_err(|e| ModelError::SidecarJson {
            path: path.into(),
            source: e,
        })?;
        text.push('\n');
        std::fs::write(path, text).map_err(|e| ModelError::io(path, e))
    }
}

/// The name under which the model compiled into the binary is passed around where a model
/// path goes (`--model built-in` also selects it).
pub const BUILT_IN: &str = "built-in:yaw.onnx";
/// The default model (`models/yaw.onnx` at build time), compiled into the binary so that a
/// copied or installed binary flies without the checkout.
pub static BUILT_IN_ONNX: &[u8] = include_bytes!("../../models/yaw.onnx");
/// Its sidecar (`models/yaw.json` at build time).
pub static BUILT_IN_SIDECAR: &str = include_str!("../../models/yaw.json");

/// Whether `path` names the built-in model (`built-in:yaw.onnx`, or `built-in` as typed).
pub fn is_built_in(path: &Path) -> bool {
    path == Path::new(BUILT_IN) || path == Path::new("built-in")
}

/// The path that names the built-in model.
pub fn built_in_path() -> PathBuf {
    PathBuf::from(BUILT_IN)
}

/// Where a loaded model came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelSource {
    /// An ONNX file (and its sidecar) on disk.
    File,
    /// The model compiled into this binary.
    BuiltIn,
}

/// A validated model file: its bytes' hash, its contract and any warnings.
#[derive(Debug, Clone, Serialize)]
pub struct LoadedContract {
    /// File or built in.
    pub source: ModelSource,
    /// The ONNX file (`built-in:yaw.onnx` for the built-in model).
    pub onnx_path: PathBuf,
    /// The sidecar, if there was one.
    pub sidecar_path: Option<PathBuf>,
    /// The contract (the sidecar's, or the paper's defaults).
    pub contract: ModelContract,
    /// sha256 of the ONNX file as read.
    pub sha256: String,
    /// Input and output shapes as declared in the ONNX graph.
    pub graph: onnx::GraphSummary,
    /// The network (input geometry, layers, head), from the sidecar.
    pub arch: Arch,
    /// Things the user should know (missing sidecar, untrained weights...).
    pub warnings: Vec<String>,
}

/// The sidecar path of a model: same directory, same stem, `.json`.
pub fn sidecar_path(onnx_path: &Path) -> PathBuf {
    onnx_path.with_extension("json")
}

/// Hex sha256 of a byte string.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// Reads and validates a model file and its sidecar. Returns the bytes (so the runtime parses
/// exactly what was hashed) and the contract.
/// [`is_built_in`] paths load the model compiled into the binary.
pub fn load(onnx_path: &Path) -> Result<(Vec<u8>, LoadedContract), ModelError> {
    let built_in = is_built_in(onnx_path);
    let onnx_path = if built_in {
        Path::new(BUILT_IN)
    } else {
        onnx_path
    };
    let bytes = if built_in {
        BUILT_IN_ONNX.to_vec()
    } else {
        std::fs::read(onnx_path).map_err(|e| ModelError::io(onnx_path, e))?
    };
    let sha = sha256_hex(&bytes);
    let graph = onnx::inspect(&bytes).map_err(|reason| ModelError::NotOnnx {
        path: onnx_path.into(),
        reason,
    })?;
    let side = sidecar_path(onnx_path);
    let mut warnings = Vec::new();
    let sidecar_text = if built_in {
        Ok(BUILT_IN_SIDECAR.to_string())
    } else {
        std::fs::read_to_string(&side)
    };
    let (contract, sidecar) = match sidecar_text {
        Ok(text) => (ModelContract::from_json(&side, &text)?, Some(side)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            warnings.push(format!(
                "no sidecar {} next to the model: assuming the paper's contract (1x3x101x101 \
                 NCHW RGB, x/127.5-1, degrees = 90 + 60*y, 90° views) and UNTRAINED provenance",
                side.display()
            ));
            (ModelContract::paper_defaults(sha.clone()), None)
        }
        Err(e) => return Err(ModelError::io(side, e)),
    };
    if sidecar.is_none() {
        contract.validate_fields()?;
    }
    if !contract.sha256.eq_ignore_ascii_case(&sha) {
        return Err(ModelError::ShaMismatch {
            path: onnx_path.into(),
            expected: contract.sha256.clone(),
            actual: sha,
        });
    }
    check_shape("input", &contract.input.shape, &graph.input_shape)?;
    check_shape("output", &contract.output.shape, &graph.output_shape)?;
    if !contract.trained {
        warnings.push(
            "UNTRAINED model: its weights are random, its yaw commands are noise; do not fly it"
                .into(),
        );
    }
    if let Some(w) = camera_mismatch(&contract, crate::tello::CAMERA_HFOV_DEG) {
        warnings.push(w);
    }
    if let Some(w) = &contract.warning {
        warnings.push(w.clone());
    }
    let arch = contract.arch()?;
    let loaded = LoadedContract {
        source: if built_in {
            ModelSource::BuiltIn
        } else {
            ModelSource::File
        },
        onnx_path: onnx_path.into(),
        sidecar_path: sidecar,
        contract,
        sha256: sha,
        graph,
        arch,
        warnings,
    };
    Ok((bytes, loaded))
}

/// The horizontal FOV of the flight input: the centre 720x720 square of a 960x720 camera frame
/// whose full width spans `camera_hfov_deg`.
pub fn flight_view_fov_deg(camera_hfov_deg: f64) -> f64 {
    2.0 * ((camera_hfov_deg.to_radians() / 2.0).tan() * 720.0 / 960.0)
        .atan()
        .to_degrees()
}

/// A warning when the model's training views do not have the flight input's geometry: a
/// feature at bearing `a` lands at `f tan(a)` from the centre, so a different FOV scales every
/// angle the network sees.
pub fn camera_mismatch(c: &ModelContract, camera_hfov_deg: f64) -> Option<String> {
    let full = matches!(
        c.arch().map(|a| a.input.crop),
        Ok(super::arch::CropKind::FullFrame)
    );
    let fly = if full {
        camera_hfov_deg
    } else {
        flight_view_fov_deg(camera_hfov_deg)
    };
    if (c.view_fov_deg - fly).abs() <= 2.0 {
        return None;
    }
    let k = (fly.to_radians() / 2.0).tan() / (c.view_fov_deg.to_radians() / 2.0).tan();
    Some(format!(
        "camera mismatch: the model was trained on {:.1}° views but the flight input ({} of a \
         {camera_hfov_deg:.0}° camera) spans {fly:.1}°: every angle looks {:.2}x {} to it",
        c.view_fov_deg,
        if full { "whole frame" } else { "centre square" },
        1.0 / k,
        if k < 1.0 { "larger" } else { "smaller" }
    ))
}

/// A graph dimension matches when equal, or when symbolic (-1) in the graph and 1 (the batch)
/// in the sidecar.
fn check_shape(what: &'static str, sidecar: &[i64], graph: &[i64]) -> Result<(), ModelError> {
    let ok = sidecar.len() == graph.len()
        && sidecar
            .iter()
            .zip(graph)
            .all(|(s, g)| s == g || (*g < 0 && *s == 1));
    if ok {
        Ok(())
    } else {
        Err(ModelError::ShapeMismatch {
            what,
            sidecar: sidecar.to_vec(),
            graph: graph.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::onnx::untrained_artifacts;
    use proptest::prelude::*;

    proptest! {
        // Hostile sidecars: arbitrary text, and the real one with one byte changed.
        #[test]
        fn sidecar_parser_never_panics(text in "\\PC{0,300}") {
            let _ = ModelContract::from_json(Path::new("x.json"), &text);
        }

        #[test]
        fn mutated_sidecar_never_panics(pos in 0usize..4000, byte in any::<u8>()) {
            let good = std::fs::read(shipped().with_extension("json")).unwrap();
            let mut bad = good.clone();
            let i = pos % bad.len();
            bad[i] = byte;
            let text = String::from_utf8_lossy(&bad);
            let _ = ModelContract::from_json(Path::new("x.json"), &text);
        }

        #[test]
        fn onnx_inspector_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let _ = crate::model::onnx::inspect(&bytes);
        }

        #[test]
        fn truncated_onnx_never_panics(cut in 0usize..200_000) {
            let good = std::fs::read(shipped()).unwrap();
            let _ = crate::model::onnx::inspect(&good[..cut.min(good.len())]);
        }
    }
    use crate::model::runtime::tests::{scratch, shipped};

    fn copy_shipped(dir: &Path) -> PathBuf {
        let p = dir.join("yaw.onnx");
        std::fs::copy(shipped(), &p).unwrap();
        std::fs::copy(shipped().with_extension("json"), dir.join("yaw.json")).unwrap();
        p
    }

    #[test]
    fn shipped_model_validates_and_says_untrained() {
        let (_, c) = load(&shipped()).unwrap();
        assert!(!c.contract.trained);
        assert!(c.warnings.iter().any(|w| w.contains("UNTRAINED")));
        assert_eq!(c.graph.input_shape, vec![1, 3, 101, 101]);
    }

    #[test]
    fn missing_sidecar_warns_and_uses_paper_defaults() {
        let dir = scratch("no-sidecar");
        let p = dir.join("bare.onnx");
        std::fs::write(&p, untrained_artifacts().unwrap().onnx).unwrap();
        let (_, c) = load(&p).unwrap();
        assert!(c.sidecar_path.is_none());
        assert!(
            c.warnings.iter().any(|w| w.contains("no sidecar")),
            "{:?}",
            c.warnings
        );
        assert_eq!(c.contract.input.normalisation, Normalisation::PAPER);
        assert_eq!(c.contract.view_fov_deg, 90.0);
    }

    #[test]
    fn corrupt_file_is_not_onnx() {
        let dir = scratch("corrupt");
        let p = copy_shipped(&dir);
        std::fs::write(&p, b"\x89PNG\r\n\x1a\n this is not a model").unwrap();
        let e = load(&p).unwrap_err();
        assert!(matches!(e, ModelError::NotOnnx { .. }), "{e}");
        // Truncated real model: caught by the decoder or by the hash.
        let bytes = untrained_artifacts().unwrap().onnx;
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        assert!(load(&p).is_err());
    }

    #[test]
    fn sha_mismatch_is_named() {
        let dir = scratch("sha");
        let p = copy_shipped(&dir);
        let mut bytes = std::fs::read(&p).unwrap();
        let n = bytes.len();
        bytes[n - 1] ^= 0x01; // flip a bit in the last weight
        std::fs::write(&p, bytes).unwrap();
        let e = load(&p).unwrap_err();
        assert!(matches!(e, ModelError::ShaMismatch { .. }), "{e}");
        assert!(e.to_string().contains("sha256 mismatch"));
    }

    #[test]
    fn sidecar_shape_contradicting_the_graph_is_an_error() {
        let dir = scratch("shape");
        let p = copy_shipped(&dir);
        // A sidecar for a 1-channel model: unsupported by this runtime.
        let mut c: ModelContract =
            serde_json::from_str(&std::fs::read_to_string(dir.join("yaw.json")).unwrap()).unwrap();
        c.input.shape = vec![1, 1, 101, 101];
        c.write(&dir.join("yaw.json")).unwrap();
        let e = load(&p).unwrap_err();
        assert!(
            matches!(
                e,
                ModelError::Unsupported {
                    field: "input.shape",
                    ..
                }
            ),
            "{e}"
        );
        // A graph declaring another output shape than the sidecar.
        let mut w = crate::model::onnx::untrained_weights();
        w.fc2_bias[0] = 0.0;
        let mut m = crate::model::onnx::trailnet_model(&w).unwrap();
        if let Some(g) = m.graph.as_mut() {
            g.output[0] = crate::model::onnx::tests_value_info("output", &[1, 3]);
        }
        let bytes = prost::Message::encode_to_vec(&m);
        std::fs::write(&p, &bytes).unwrap();
        let mut c = ModelContract::paper_defaults(sha256_hex(&bytes));
        c.trained = true;
        c.write(&dir.join("yaw.json")).unwrap();
        let e = load(&p).unwrap_err();
        assert!(
            matches!(e, ModelError::ShapeMismatch { what: "output", .. }),
            "{e}"
        );
    }

    #[test]
    fn bad_json_is_a_typed_error() {
        let dir = scratch("json");
        let p = copy_shipped(&dir);
        std::fs::write(dir.join("yaw.json"), "{\"format\": \"tello-yaw-model\", ").unwrap();
        assert!(matches!(
            load(&p).unwrap_err(),
            ModelError::SidecarJson { .. }
        ));
        std::fs::write(dir.join("yaw.json"), "{\"format\": \"tello-yaw-model\"}").unwrap();
        let e = load(&p).unwrap_err();
        assert!(crate::exit::causes(&e).contains("missing field"), "{e}");
    }

    #[test]
    fn a_sidecar_from_before_arch_loads_as_the_trailnet_preset_and_predicts_as_before() {
        use crate::model::arch::{Arch, CropKind, Head};
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let model = dir.join("legacy-trailnet-v1.onnx");
        let (_, c) = load(&model).unwrap();
        assert!(matches!(
            c.contract.architecture,
            Some(ArchitectureField::Named(_))
        ));
        let preset = Arch::preset("trailnet-leaky0.05").unwrap();
        assert_eq!(c.arch.name, preset.name);
        assert_eq!(c.arch.layers, preset.layers);
        assert_eq!(c.arch.head, Head::Regression { range_deg: 60.0 });
        assert_eq!(c.arch.input.crop, CropKind::CentreSquare);
        assert_eq!((c.arch.input.width, c.arch.input.height), (101, 101));
        assert!((c.arch.input.view_fov_deg - 55.412_929_534_912_11).abs() < 1e-9);
        // The outputs onnxruntime gave for this file (scripts/golden-default-model.py).
        let golden: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("legacy-trailnet-v1.golden.json")).unwrap(),
        )
        .unwrap();
        let mut m = crate::model::YawModel::load(&model).unwrap();
        let n = 3 * 101 * 101;
        let inputs: [(&str, Vec<f32>); 3] = [
            ("zeros", vec![0.0; n]),
            (
                "pattern37",
                (0..n)
                    .map(|i| ((i * 37 % 255) as f64 / 127.5 - 1.0) as f32)
                    .collect(),
            ),
            (
                "pattern11",
                (0..n)
                    .map(|i| (((i * 11 + 5) % 251) as f64 / 125.5 - 1.0) as f32)
                    .collect(),
            ),
        ];
        for (name, x) in inputs {
            let want = golden["outputs"][name][0].as_f64().unwrap();
            let p = m.predict(&x).unwrap();
            assert!(
                (f64::from(p.y_raw) - want).abs() < 1e-5,
                "{name}: {} vs onnxruntime {want}",
                p.y_raw
            );
            assert!((p.degrees - (90.0 + 60.0 * want)).abs() < 1e-3);
            assert_eq!(p.confidence, None);
        }
    }

    #[test]
    fn missing_model_is_io() {
        assert!(matches!(
            load(Path::new("/nonexistent/yaw.onnx")),
            Err(ModelError::Io { .. })
        ));
    }

    #[test]
    fn built_in_model_is_the_shipped_default_and_needs_no_file() {
        let (bytes, c) = load(&built_in_path()).unwrap();
        assert_eq!(c.source, ModelSource::BuiltIn);
        assert!(
            c.contract.trained,
            "the built-in model is the trained default"
        );
        let on_disk = std::fs::read(shipped().with_file_name("yaw.onnx")).unwrap();
        assert_eq!(bytes, on_disk, "built-in bytes are models/yaw.onnx");
        assert_eq!(c.sha256, sha256_hex(&on_disk));
        // `built-in` as typed on the command line names it too; a file path does not.
        assert!(is_built_in(Path::new("built-in")));
        assert!(!is_built_in(Path::new("models/yaw.onnx")));
        let (_, f) = load(&shipped().with_file_name("yaw.onnx")).unwrap();
        assert_eq!(f.source, ModelSource::File);
        let json = serde_json::to_value(&c).unwrap();
        assert_eq!(json["source"], "built-in");
        assert_eq!(serde_json::to_value(&f).unwrap()["source"], "file");
    }
}
