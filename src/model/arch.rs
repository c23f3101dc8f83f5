//! The network as one serialisable description ([`Arch`]): the picture it takes (input
//! geometry), its layers, its head and its initialisation. Stored in the model contract's
//! `architecture`; the trainer, the ONNX writer, the runtime, the renderer and the video path
//! all read their shapes from it. The paper's nine TrailNet variants and the newer presets are
//! named [`Arch::preset`]s.
//!
//! [`HeadingMap`] is the one place that turns network outputs into a heading in degrees (and a
//! confidence) and labels into training targets.

use serde::{Deserialize, Serialize};

use super::onnx::Activation;
use super::ModelError;

pub use crate::tello::{CAMERA_ASPECT, CAMERA_HFOV_DEG};

/// Which part of which picture becomes the network input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CropKind {
    /// The largest centred square of the 960x720 camera frame (55.4° of the 70° camera).
    CentreSquare,
    /// The whole 70° x 55.4° frame, resized to `width` x `height` (squeezed if the aspect differs).
    FullFrame,
    /// Planar views cut from 360° frames (the paper's square 90° views).
    Pano,
}

impl CropKind {
    /// The kebab-case name (as in JSON and on the command line).
    pub fn name(self) -> &'static str {
        match self {
            CropKind::CentreSquare => "centre-square",
            CropKind::FullFrame => "full-frame",
            CropKind::Pano => "pano",
        }
    }
}

/// The picture the network sees: which crop, its size and its field of view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InputGeometry {
    /// Which crop.
    pub crop: CropKind,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Horizontal field of view of the picture, degrees.
    pub view_fov_deg: f64,
    /// Pictures per input: 1 (the current one) or more, the k-th taken `k * frame_gap_s`
    /// before the current one; stacked as channels (`3 * frames` of them, the current
    /// picture's first) and, in view sets and rendered inputs, as `frames * height` rows (the
    /// current picture on top).
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub frames: usize,
    /// Seconds between two pictures of one input (with `frames` > 1).
    #[serde(default, skip_serializing_if = "is_zero_gap")]
    pub frame_gap_s: f64,
}

fn one_frame() -> usize {
    1
}

fn is_one_frame(n: &usize) -> bool {
    *n == 1
}

fn is_zero_gap(s: &f64) -> bool {
    *s == 0.0
}

/// The most pictures one input may stack.
pub const MAX_FRAMES: usize = 4;

/// Vertical FOV of the whole camera frame (pinhole, 4:3): the same as the centre square's.
pub fn camera_vfov_deg() -> f64 {
    2.0 * ((CAMERA_HFOV_DEG.to_radians() / 2.0).tan() * CAMERA_ASPECT)
        .atan()
        .to_degrees()
}

impl InputGeometry {
    /// The centre square of the camera at `side` x `side`.
    pub fn centre_square(side: usize) -> Self {
        Self {
            crop: CropKind::CentreSquare,
            width: side,
            height: side,
            view_fov_deg: camera_vfov_deg(),
            frames: 1,
            frame_gap_s: 0.0,
        }
    }

    /// The whole camera frame at `width` x `height`.
    pub fn full_frame(width: usize, height: usize) -> Self {
        Self {
            crop: CropKind::FullFrame,
            width,
            height,
            view_fov_deg: CAMERA_HFOV_DEG,
            frames: 1,
            frame_gap_s: 0.0,
        }
    }

    /// The paper's square planar views of a 360° frame.
    pub fn pano(side: usize, view_fov_deg: f64) -> Self {
        Self {
            crop: CropKind::Pano,
            width: side,
            height: side,
            view_fov_deg,
            frames: 1,
            frame_gap_s: 0.0,
        }
    }

    /// The geometry a sidecar written before `Arch` existed was made with: its `view_fov_deg`
    /// names the crop (90° the paper's pano views, anything else the centre square it was
    /// recorded at), always 101x101.
    pub fn legacy(view_fov_deg: f64) -> Self {
        if (view_fov_deg - CAMERA_HFOV_DEG).abs() < 0.01 {
            Self::full_frame(101, 101)
        } else if (view_fov_deg - camera_vfov_deg()).abs() < 0.5 {
            Self {
                view_fov_deg,
                ..Self::centre_square(101)
            }
        } else {
            Self::pano(101, view_fov_deg)
        }
    }

    /// Vertical field of view, degrees (a squeezed full frame keeps the camera's).
    pub fn view_vfov_deg(&self) -> f64 {
        match self.crop {
            CropKind::FullFrame => camera_vfov_deg(),
            CropKind::CentreSquare | CropKind::Pano => self.view_fov_deg,
        }
    }

    /// Horizontal focal length in pixels: `(width / 2) / tan(fov / 2)`.
    pub fn focal_x_px(&self) -> f64 {
        (self.width as f64 / 2.0) / (self.view_fov_deg.to_radians() / 2.0).tan()
    }

    /// Vertical focal length in pixels.
    pub fn focal_y_px(&self) -> f64 {
        (self.height as f64 / 2.0) / (self.view_vfov_deg().to_radians() / 2.0).tan()
    }

    /// Whether two geometries make the same picture (FOVs within 0.01°, the same pictures per
    /// input 1 ms apart or closer).
    pub fn same_picture(&self, other: &InputGeometry) -> bool {
        self.crop == other.crop
            && self.width == other.width
            && self.height == other.height
            && (self.view_fov_deg - other.view_fov_deg).abs() < 0.01
            && self.frames == other.frames
            && (self.frames <= 1 || (self.frame_gap_s - other.frame_gap_s).abs() < 1e-3)
    }

    /// A one-line description, e.g. `full-frame 101x101, 70.0°` (with `, 2 pictures 1.00 s
    /// apart` for a stack).
    pub fn describe(&self) -> String {
        let stack = if self.frames > 1 {
            format!(", {} pictures {:.2} s apart", self.frames, self.frame_gap_s)
        } else {
            String::new()
        };
        format!(
            "{} {}x{}, {:.1}° x {:.1}°{stack}",
            self.crop.name(),
            self.width,
            self.height,
            self.view_fov_deg,
            self.view_vfov_deg()
        )
    }

    /// Pictures per input (at least 1).
    pub fn frames(&self) -> usize {
        self.frames.max(1)
    }

    /// Channels of the input tensor: 3 per picture.
    pub fn channels(&self) -> usize {
        3 * self.frames()
    }

    /// Bytes of one RGB24 input: `frames` pictures of `width` x `height`, stacked as rows.
    pub fn rgb_len(&self) -> usize {
        self.width * self.height * 3 * self.frames()
    }

    /// Checks the stack: 1..=[`MAX_FRAMES`] pictures, a gap of (0, 5] s with more than one.
    pub fn check_frames(&self) -> Result<(), String> {
        if !(1..=MAX_FRAMES).contains(&self.frames) {
            return Err(format!(
                "{} pictures per input (1..={MAX_FRAMES})",
                self.frames
            ));
        }
        if self.frames > 1
            && !(self.frame_gap_s.is_finite() && self.frame_gap_s > 0.0 && self.frame_gap_s <= 5.0)
        {
            return Err(format!(
                "{} s between pictures (with {} per input: (0, 5])",
                self.frame_gap_s, self.frames
            ));
        }
        Ok(())
    }

    /// The region of a `frame_w` x `frame_h` camera frame this geometry takes, `(x, y, w, h)`
    /// in pixels: the centre square, or the whole frame. A pano model flies on the centre
    /// square (with a camera-mismatch warning: its views were 90°).
    pub fn camera_region(&self, frame_w: u32, frame_h: u32) -> (u32, u32, u32, u32) {
        match self.crop {
            CropKind::FullFrame => (0, 0, frame_w, frame_h),
            CropKind::CentreSquare | CropKind::Pano => {
                let side = frame_w.min(frame_h);
                ((frame_w - side) / 2, (frame_h - side) / 2, side, side)
            }
        }
    }

    /// Number of f32 values of one NCHW input tensor.
    pub fn input_len(&self) -> usize {
        self.channels() * self.width * self.height
    }
}

/// One layer of the network body.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Layer {
    /// Convolution (square kernel, zero padding), optional batch norm, activation, optional
    /// 2x2/2 max-pool (after the activation).
    Conv {
        /// Kernel side.
        k: usize,
        /// Output maps.
        maps: usize,
        /// Stride.
        stride: usize,
        /// Zero padding on every side.
        pad: usize,
        /// Batch norm between the convolution and the activation.
        batch_norm: bool,
        /// Activation.
        act: Activation,
        /// A 2x2 max-pool with stride 2 after the activation.
        pool: bool,
    },
    /// Mean over the spatial dimensions (maps x h x w -> maps).
    GlobalAvgPool,
    /// Fully connected layer with an activation (the input is flattened in CHW order).
    Dense {
        /// Output units.
        units: usize,
        /// Activation.
        act: Activation,
    },
    /// Dropout (training only; the identity at inference).
    Dropout {
        /// Drop probability.
        p: f32,
    },
}

/// What the last dense layer's outputs mean and how they are trained.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Head {
    /// One output through tanh, `heading = 90 + range_deg * y`, trained with MSE (the paper's).
    Regression {
        /// Degrees of heading for y = ±1 (60 in the paper).
        range_deg: f64,
    },
    /// Left / straight / right through softmax (the paper's sanity check), cross-entropy.
    Class3 {
        /// Half-width of "straight", degrees.
        beta_deg: f64,
    },
    /// `n` bins over bearings -range..range (centres, both ends included), softmax, trained
    /// with cross-entropy against Gaussian soft labels of width `sigma_deg`.
    Bins {
        /// Number of bins (odd, so that one is straight ahead).
        n: usize,
        /// Bearing of the outermost bin centres, degrees.
        range_deg: f64,
        /// Width of the soft labels, degrees.
        sigma_deg: f64,
    },
}

impl Head {
    /// Number of network outputs.
    pub fn outputs(&self) -> usize {
        match *self {
            Head::Regression { .. } => 1,
            Head::Class3 { .. } => 3,
            Head::Bins { n, .. } => n,
        }
    }

    /// Short name, e.g. `bins25`.
    pub fn label(&self) -> String {
        match *self {
            Head::Regression { .. } => "regression".into(),
            Head::Class3 { .. } => "class3".into(),
            Head::Bins { n, .. } => format!("bins{n}"),
        }
    }
}

/// How the weights start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Init {
    /// He/Kaiming uniform for the weights (gain for the layer's activation), zero biases.
    #[default]
    He,
    /// Giusti et al.: U(-0.05, 0.05) for every parameter (the paper's Table II).
    Giusti,
}

/// The whole network: input geometry, body, head, init.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Arch {
    /// Name (a preset's name, or the user's).
    pub name: String,
    /// The picture it takes.
    pub input: InputGeometry,
    /// The body, in order. A final linear layer to the head's outputs follows implicitly.
    pub layers: Vec<Layer>,
    /// The head.
    pub head: Head,
    /// Initialisation.
    #[serde(default)]
    pub init: Init,
}

/// The shape flowing between layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// Maps x height x width.
    Maps(usize, usize, usize),
    /// A flat vector.
    Flat(usize),
}

impl Shape {
    /// Number of values.
    pub fn len(&self) -> usize {
        match *self {
            Shape::Maps(c, h, w) => c * h * w,
            Shape::Flat(n) => n,
        }
    }

    /// Whether it holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The paper's TrailNet variant names (`--variant`).
pub const PAPER_VARIANTS: [&str; 9] = [
    "tanh",
    "relu",
    "relu-dropout0.2",
    "relu-dropout0.3",
    "relu-dropout0.5",
    "relu-bn",
    "leaky0.01",
    "leaky0.05",
    "leaky0.1",
];

/// The paper's label range: headings 90 ± 60°.
pub const PAPER_RANGE_DEG: f64 = 60.0;

/// The presets that are not paper variants.
pub const NEW_PRESETS: [&str; 4] = [
    "trailnet-bins-full-frame",
    "small-bins-full-frame",
    "small-bins-centre-square",
    "small-bins-full-frame-2x1s",
];

/// The bins head of the new presets: 25 bins over ±60°, σ 6°.
pub const BINS25: Head = Head::Bins {
    n: 25,
    range_deg: 60.0,
    sigma_deg: 6.0,
};

fn conv(
    k: usize,
    maps: usize,
    stride: usize,
    pad: usize,
    bn: bool,
    act: Activation,
    pool: bool,
) -> Layer {
    Layer::Conv {
        k,
        maps,
        stride,
        pad,
        batch_norm: bn,
        act,
        pool,
    }
}

impl Arch {
    /// TrailNet (four 4x4/32 convolutions each followed by a 2x2 max-pool, dense 200) with the
    /// given activation, dropout, batch norm and head, on `input`.
    pub fn trailnet(
        name: &str,
        input: InputGeometry,
        act: Activation,
        dropout: f32,
        batch_norm: bool,
        head: Head,
        init: Init,
    ) -> Self {
        let mut layers: Vec<Layer> = (0..4)
            .map(|_| conv(4, 32, 1, 0, batch_norm, act, true))
            .collect();
        layers.push(Layer::Dense { units: 200, act });
        if dropout > 0.0 {
            layers.push(Layer::Dropout { p: dropout });
        }
        Self {
            name: name.into(),
            input,
            layers,
            head,
            init,
        }
    }

    /// The paper's variant `v` (a [`PAPER_VARIANTS`] name, optionally suffixed `-class3`) at
    /// `input`, with Giusti's init.
    pub fn paper(v: &str, input: InputGeometry) -> Result<Self, ModelError> {
        let (base, head) = match v.strip_suffix("-class3") {
            Some(b) => (b, Head::Class3 { beta_deg: 15.0 }),
            None => (v, Head::Regression { range_deg: 60.0 }),
        };
        let leaky = |alpha| Activation::Leaky { alpha };
        let (act, dropout, bn) = match base {
            "tanh" => (Activation::Tanh, 0.0, false),
            "relu" => (Activation::Relu, 0.0, false),
            "relu-dropout0.2" => (Activation::Relu, 0.2, false),
            "relu-dropout0.3" => (Activation::Relu, 0.3, false),
            "relu-dropout0.5" => (Activation::Relu, 0.5, false),
            "relu-bn" => (Activation::Relu, 0.0, true),
            "leaky0.01" => (leaky(0.01), 0.0, false),
            "leaky0.05" => (leaky(0.05), 0.0, false),
            "leaky0.1" => (leaky(0.1), 0.0, false),
            _ => {
                return Err(ModelError::BadArch(format!(
                    "unknown variant {v:?}; known: {} (append -class3 for the 3-class head)",
                    PAPER_VARIANTS.join(", ")
                )))
            }
        };
        Ok(Self::trailnet(
            &format!("trailnet-{v}"),
            input,
            act,
            dropout,
            bn,
            head,
            Init::Giusti,
        ))
    }

    /// The small modern network: six 3x3 convolutions (stride 2 but the last), 32-64-64-128-128-128
    /// maps, batch norm, ReLU, global average pooling, 25 bins over ±60°.
    pub fn small(name: &str, input: InputGeometry) -> Self {
        let maps = [32, 64, 64, 128, 128, 128];
        let mut layers: Vec<Layer> = maps
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                conv(
                    3,
                    m,
                    if i < 5 { 2 } else { 1 },
                    1,
                    true,
                    Activation::Relu,
                    false,
                )
            })
            .collect();
        layers.push(Layer::GlobalAvgPool);
        Self {
            name: name.into(),
            input,
            layers,
            head: BINS25,
            init: Init::He,
        }
    }

    /// Every preset's name: the paper's variants as `trailnet-V` (and `V`), then the new ones.
    pub fn preset_names() -> Vec<String> {
        PAPER_VARIANTS
            .iter()
            .map(|v| format!("trailnet-{v}"))
            .chain(NEW_PRESETS.iter().map(|s| s.to_string()))
            .collect()
    }

    /// A preset by name: `trailnet-V` or `V` for the paper's variant V (centre square
    /// 101x101, the flight geometry; `-class3` allowed), or one of [`NEW_PRESETS`].
    pub fn preset(name: &str) -> Result<Self, ModelError> {
        let square = InputGeometry::centre_square(101);
        let full = InputGeometry::full_frame(101, 101);
        match name {
            "trailnet-bins-full-frame" => Ok(Self::trailnet(
                name,
                full,
                Activation::Relu,
                0.0,
                true,
                BINS25,
                Init::He,
            )),
            "small-bins-full-frame" => Ok(Self::small(name, full)),
            "small-bins-centre-square" => Ok(Self::small(name, square)),
            // The current picture and the one of a second before (docs/EXPERIMENTS.md, E24).
            "small-bins-full-frame-2x1s" => Ok(Self::small(
                name,
                InputGeometry {
                    frames: 2,
                    frame_gap_s: 1.0,
                    ..full
                },
            )),
            _ => {
                let v = name.strip_prefix("trailnet-").unwrap_or(name);
                Self::paper(v, square).map_err(|_| {
                    ModelError::BadArch(format!(
                        "unknown architecture {name:?}; presets: {}",
                        Self::preset_names().join(", ")
                    ))
                })
            }
        }
    }

    /// A preset name, or a path to an `Arch` JSON file.
    pub fn from_name_or_file(s: &str) -> Result<Self, ModelError> {
        let p = std::path::Path::new(s);
        if s.ends_with(".json") || p.is_file() {
            let text = std::fs::read_to_string(p).map_err(|e| ModelError::io(p, e))?;
            let a: Arch = serde_json::from_str(&text)
                .map_err(|e| ModelError::BadArch(format!("{}: {e}", p.display())))?;
            a.validate()?;
            Ok(a)
        } else {
            Self::preset(s)
        }
    }

    /// The shape after each layer (index i: after `layers[i]`), then the head's output; an
    /// error names the first layer that does not fit.
    pub fn shapes(&self) -> Result<Vec<Shape>, ModelError> {
        let bad = |i: usize, why: String| Err(ModelError::BadArch(format!("layer {i}: {why}")));
        let g = &self.input;
        if g.width == 0 || g.height == 0 || g.width > 1024 || g.height > 1024 {
            return Err(ModelError::BadArch(format!(
                "input {}x{} (1..=1024 each)",
                g.width, g.height
            )));
        }
        g.check_frames()
            .map_err(|e| ModelError::BadArch(format!("input: {e}")))?;
        let mut s = Shape::Maps(g.channels(), g.height, g.width);
        let mut out = Vec::with_capacity(self.layers.len() + 1);
        for (i, l) in self.layers.iter().enumerate() {
            s = match (*l, s) {
                (
                    Layer::Conv {
                        k,
                        maps,
                        stride,
                        pad,
                        pool,
                        ..
                    },
                    Shape::Maps(_, h, w),
                ) => {
                    if !(1..=7).contains(&k) || !(1..=4).contains(&stride) || pad >= k || maps == 0
                    {
                        return bad(
                            i,
                            format!("conv k {k} stride {stride} pad {pad} maps {maps}"),
                        );
                    }
                    let (hp, wp) = (h + 2 * pad, w + 2 * pad);
                    if hp < k || wp < k {
                        return bad(i, format!("a {k}x{k} kernel does not fit {h}x{w}"));
                    }
                    let (mut oh, mut ow) = ((hp - k) / stride + 1, (wp - k) / stride + 1);
                    if pool {
                        if oh < 2 || ow < 2 {
                            return bad(i, format!("2x2 pool of {oh}x{ow}"));
                        }
                        (oh, ow) = (oh / 2, ow / 2);
                    }
                    Shape::Maps(maps, oh, ow)
                }
                (Layer::Conv { .. }, Shape::Flat(_)) => {
                    return bad(i, "a convolution after a flat layer".into())
                }
                (Layer::GlobalAvgPool, Shape::Maps(c, _, _)) => Shape::Flat(c),
                (Layer::GlobalAvgPool, Shape::Flat(_)) => {
                    return bad(i, "global average pool of a flat vector".into())
                }
                (Layer::Dense { units, .. }, _) => {
                    if units == 0 {
                        return bad(i, "dense layer of 0 units".into());
                    }
                    Shape::Flat(units)
                }
                (Layer::Dropout { p }, s) => {
                    if !(0.0..1.0).contains(&p) {
                        return bad(i, format!("dropout {p} (0 <= p < 1)"));
                    }
                    s
                }
            };
            out.push(s);
        }
        out.push(Shape::Flat(self.head.outputs()));
        Ok(out)
    }

    /// Checks the layers fit the input and the head is sane.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.shapes()?;
        let g = &self.input;
        let open_range = |v: f64, hi: f64| v.is_finite() && v > 0.0 && v < hi;
        if !open_range(g.view_fov_deg, 180.0) {
            return Err(ModelError::BadArch(format!(
                "view_fov_deg {} (0 < fov < 180)",
                g.view_fov_deg
            )));
        }
        match self.head {
            Head::Regression { range_deg } if !open_range(range_deg, 180.000_001) => Err(
                ModelError::BadArch(format!("regression range {range_deg}° (0 < r <= 180)")),
            ),
            Head::Class3 { beta_deg } if !open_range(beta_deg, 90.0) => Err(
                ModelError::BadArch(format!("class3 beta {beta_deg}° (0 < beta < 90)")),
            ),
            Head::Bins {
                n,
                range_deg,
                sigma_deg,
            } if !(3..=361).contains(&n)
                || !open_range(range_deg, 180.000_001)
                || !open_range(sigma_deg, f64::INFINITY) =>
            {
                Err(ModelError::BadArch(format!(
                    "bins n {n} range {range_deg}° sigma {sigma_deg}° (3 <= n <= 361, 0 < range <= 180, sigma > 0)"
                )))
            }
            _ => Ok(()),
        }
    }

    /// The input tensor's shape, `[1, 3 * frames, height, width]`.
    pub fn input_shape(&self) -> [usize; 4] {
        [
            1,
            self.input.channels(),
            self.input.height,
            self.input.width,
        ]
    }

    /// The output tensor's shape, `[1, outputs]`.
    pub fn output_shape(&self) -> [usize; 2] {
        [1, self.head.outputs()]
    }

    /// The heading map of this network's head.
    pub fn heading_map(&self) -> HeadingMap {
        HeadingMap::new(self.head)
    }

    /// Whether this is one of the paper's TrailNet variants with a regression head and no
    /// batch norm, exactly as the paper has it (the fast inference rewrites know its shape).
    pub fn trailnet_activation(&self) -> Option<Activation> {
        let Some(Layer::Conv { act, .. }) = self.layers.first() else {
            return None;
        };
        let want = Self::trailnet("", self.input, *act, 0.0, false, self.head, self.init);
        (self.layers[..5] == want.layers[..] && self.input.width == 101 && self.input.height == 101)
            .then_some(*act)
    }

    /// Number of trainable parameters (batch norm's scale and shift included).
    pub fn param_count(&self) -> Result<usize, ModelError> {
        let shapes = self.shapes()?;
        let mut prev = Shape::Maps(self.input.channels(), self.input.height, self.input.width);
        let mut n = 0;
        for (l, s) in self.layers.iter().zip(&shapes) {
            match *l {
                Layer::Conv {
                    k,
                    maps,
                    batch_norm,
                    ..
                } => {
                    let ci = match prev {
                        Shape::Maps(c, _, _) => c,
                        Shape::Flat(c) => c,
                    };
                    n += k * k * ci * maps + maps + if batch_norm { 2 * maps } else { 0 };
                }
                Layer::Dense { units, .. } => n += prev.len() * units + units,
                _ => {}
            }
            prev = *s;
        }
        Ok(n + prev.len() * self.head.outputs() + self.head.outputs())
    }

    /// A one-line summary, e.g. `small-bins-full-frame: full-frame 101x101, 70.0°; 6 conv, gap; bins25`.
    pub fn summary(&self) -> String {
        let convs = self
            .layers
            .iter()
            .filter(|l| matches!(l, Layer::Conv { .. }))
            .count();
        let dense = self
            .layers
            .iter()
            .filter(|l| matches!(l, Layer::Dense { .. }))
            .count();
        let gap = self
            .layers
            .iter()
            .any(|l| matches!(l, Layer::GlobalAvgPool));
        format!(
            "{}: {}; {convs} conv{}, {dense} dense; {}",
            self.name,
            self.input.describe(),
            if gap { " + global average pool" } else { "" },
            self.head.label()
        )
    }
}

/// The parameters of one layer at inference, in PyTorch layouts (batch norm folded into the
/// convolution before it, dropout gone).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum LayerParams {
    /// A convolution: weight OIHW `[maps, c_in, k, k]`, bias `[maps]`.
    Conv {
        /// OIHW weight.
        weight: Vec<f32>,
        /// Bias.
        bias: Vec<f32>,
    },
    /// A dense layer: weight `[units, inputs]` (inputs in CHW flatten order), bias `[units]`.
    Dense {
        /// Row-major `[out, in]` weight.
        weight: Vec<f32>,
        /// Bias.
        bias: Vec<f32>,
    },
    /// A layer without parameters (global average pool, dropout).
    None,
}

/// Every parameter of an [`Arch`] at inference: one [`LayerParams`] per layer, then the head's
/// linear layer (`[outputs, inputs]`, `[outputs]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArchWeights {
    /// One entry per `Arch::layers` entry.
    pub layers: Vec<LayerParams>,
    /// Head weight `[outputs, inputs]`.
    pub head_weight: Vec<f32>,
    /// Head bias `[outputs]`.
    pub head_bias: Vec<f32>,
}

/// A network output turned into a heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Heading {
    /// Heading t in degrees (90 = straight ahead; t < 90: the way is right of centre).
    pub heading_deg: f64,
    /// The probability mass behind it (bins, class3); `None` for a regression head, which
    /// gives no confidence.
    pub confidence: Option<f64>,
}

/// Bins on each side of the most likely one that the decoded heading averages over.
pub const BINS_WINDOW: usize = 2;

/// The one mapping between network outputs and headings, and between labels and targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingMap {
    head: Head,
}

impl HeadingMap {
    /// The map of a head.
    pub fn new(head: Head) -> Self {
        Self { head }
    }

    /// The head.
    pub fn head(&self) -> Head {
        self.head
    }

    /// The headings the network can express, `[lo, hi]` degrees (the controller's clamp).
    pub fn heading_range(&self) -> (f64, f64) {
        let r = match self.head {
            Head::Regression { range_deg } => range_deg,
            // The classes are read from the paper's labels, 30..150°.
            Head::Class3 { .. } => PAPER_RANGE_DEG,
            Head::Bins { range_deg, .. } => range_deg,
        };
        (90.0 - r, 90.0 + r)
    }

    /// Number of outputs the map reads.
    pub fn outputs(&self) -> usize {
        self.head.outputs()
    }

    /// Heading of bin `i`: bins run from bearing -range (heading 90 + range, way on to the left)
    /// to +range (heading 90 - range).
    pub fn bin_heading(&self, i: usize) -> f64 {
        match self.head {
            Head::Bins { n, range_deg, .. } => {
                let bearing = -range_deg + 2.0 * range_deg * i as f64 / (n - 1) as f64;
                90.0 - bearing
            }
            _ => 90.0,
        }
    }

    /// The heading and confidence of one output vector (`outputs()` values: the tanh output,
    /// or probabilities). `None` for a wrong length or non-finite values.
    pub fn decode(&self, y: &[f32]) -> Option<Heading> {
        if y.len() != self.outputs() || y.iter().any(|v| !v.is_finite()) {
            return None;
        }
        match self.head {
            Head::Regression { range_deg } => Some(Heading {
                heading_deg: 90.0 + range_deg * f64::from(y[0].clamp(-1.0, 1.0)),
                confidence: None,
            }),
            Head::Class3 { beta_deg } => {
                // Classes in the trainer's order (eval::class_of): heading below 90 - β (way
                // on to the right), straight, above 90 + β (way on to the left).
                let p: Vec<f64> = y.iter().map(|v| f64::from(v.max(0.0))).collect();
                let total: f64 = p.iter().sum();
                if total <= 0.0 {
                    return None;
                }
                let best = (0..3).fold(0, |b, i| if p[i] > p[b] { i } else { b });
                let heading = [90.0 - 2.0 * beta_deg, 90.0, 90.0 + 2.0 * beta_deg][best];
                Some(Heading {
                    heading_deg: heading,
                    confidence: Some(p[best] / total),
                })
            }
            Head::Bins { n, .. } => {
                let p: Vec<f64> = y.iter().map(|v| f64::from(v.max(0.0))).collect();
                let total: f64 = p.iter().sum();
                if total <= 0.0 {
                    return None;
                }
                let best = (0..n).fold(0, |b, i| if p[i] > p[b] { i } else { b });
                let lo = best.saturating_sub(BINS_WINDOW);
                let hi = (best + BINS_WINDOW).min(n - 1);
                let mass: f64 = p[lo..=hi].iter().sum();
                let mean = (lo..=hi).map(|i| p[i] * self.bin_heading(i)).sum::<f64>() / mass;
                Some(Heading {
                    heading_deg: mean,
                    confidence: Some(mass / total),
                })
            }
        }
    }

    /// Maps the raw outputs for a mirrored picture (left and right swapped) to the outputs of
    /// the picture itself: the bins and the three classes in reverse order (the bins' headings
    /// are symmetric about 90°, [`Self::bin_heading`]; class 0 is the way on to the right, 2 to
    /// the left), the regression value negated.
    pub fn unmirror(&self, y: &mut [f32]) {
        match self.head {
            Head::Regression { .. } => y.iter_mut().for_each(|v| *v = -*v),
            Head::Class3 { .. } | Head::Bins { .. } => y.reverse(),
        }
    }

    /// The regression target of a label heading: `(t - 90) / range`, clipped to [-1, 1].
    pub fn regression_target(&self, heading_deg: f64) -> f32 {
        let (lo, hi) = self.heading_range();
        let r = (hi - lo) / 2.0;
        (((heading_deg - 90.0) / r).clamp(-1.0, 1.0)) as f32
    }

    /// The heading of a regression target (the inverse of [`Self::regression_target`] inside
    /// the range): `90 + range * y`.
    pub fn heading_of_target(&self, y: f32) -> f64 {
        let (lo, hi) = self.heading_range();
        90.0 + (hi - lo) / 2.0 * f64::from(y.clamp(-1.0, 1.0))
    }

    /// The class of a label heading for the 3-class head: 0 for t < 90 - β, 1 straight,
    /// 2 for t > 90 + β.
    pub fn class_target(heading_deg: f64, beta_deg: f64) -> usize {
        let e = heading_deg - 90.0;
        if e < -beta_deg {
            0
        } else if e <= beta_deg {
            1
        } else {
            2
        }
    }

    /// Soft labels of a heading over the bins: a Gaussian of width σ around the heading
    /// (clipped into the range), normalised to sum 1. Empty for other heads.
    pub fn soft_bins(&self, heading_deg: f64) -> Vec<f32> {
        let Head::Bins {
            n,
            range_deg,
            sigma_deg,
        } = self.head
        else {
            return Vec::new();
        };
        let t = heading_deg.clamp(90.0 - range_deg, 90.0 + range_deg);
        let w: Vec<f64> = (0..n)
            .map(|i| (-0.5 * ((self.bin_heading(i) - t) / sigma_deg).powi(2)).exp())
            .collect();
        let s: f64 = w.iter().sum();
        w.iter().map(|v| (v / s) as f32).collect()
    }

    /// The training target vector of a label heading (what the loss compares with): the
    /// regression value, the one-hot class, or the soft bins.
    pub fn target(&self, heading_deg: f64) -> Vec<f32> {
        match self.head {
            Head::Regression { .. } => vec![self.regression_target(heading_deg)],
            Head::Class3 { beta_deg } => {
                let mut v = vec![0.0; 3];
                v[Self::class_target(heading_deg, beta_deg)] = 1.0;
                v
            }
            Head::Bins { .. } => self.soft_bins(heading_deg),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_valid_and_its_shapes_follow_the_input() {
        for name in Arch::preset_names() {
            let a = Arch::preset(&name).unwrap();
            a.validate().unwrap();
            assert_eq!(a.name, name);
        }
        let t = Arch::preset("leaky0.05").unwrap();
        let s = t.shapes().unwrap();
        assert_eq!(s[3], Shape::Maps(32, 3, 3));
        assert_eq!(s[4], Shape::Flat(200));
        assert_eq!(t.param_count().unwrap(), 108_817);
        let m = Arch::preset("small-bins-full-frame").unwrap();
        let s = m.shapes().unwrap();
        assert_eq!(s[0], Shape::Maps(32, 51, 51));
        assert_eq!(s[5], Shape::Maps(128, 4, 4));
        assert_eq!(s[6], Shape::Flat(128));
        assert_eq!(*s.last().unwrap(), Shape::Flat(25));
        assert!(m.trailnet_activation().is_none());
        assert!(t.trailnet_activation().is_some());
        assert!(Arch::preset("nope").is_err());
    }

    #[test]
    fn an_arch_round_trips_through_json_and_bad_ones_name_the_layer() {
        let a = Arch::preset("trailnet-bins-full-frame").unwrap();
        let j = serde_json::to_string(&a).unwrap();
        assert_eq!(serde_json::from_str::<Arch>(&j).unwrap(), a);
        let mut tiny = a.clone();
        tiny.input.width = 20;
        let e = tiny.validate().unwrap_err().to_string();
        assert!(e.contains("layer"), "{e}");
    }

    #[test]
    fn regression_map_round_trips_labels() {
        let m = HeadingMap::new(Head::Regression { range_deg: 60.0 });
        for t in [30.0, 60.0, 90.0, 117.5, 150.0] {
            let y = m.target(t);
            let h = m.decode(&y).unwrap();
            assert!((h.heading_deg - t).abs() < 1e-4, "{t} -> {h:?}");
            assert_eq!(h.confidence, None);
        }
        assert_eq!(m.heading_range(), (30.0, 150.0));
        assert_eq!(m.target(200.0), vec![1.0]);
    }

    #[test]
    fn bins_map_round_trips_labels_and_reports_confidence() {
        let m = HeadingMap::new(BINS25);
        for t in [40.0, 75.0, 90.0, 102.5, 140.0] {
            let p = m.target(t);
            assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            let h = m.decode(&p).unwrap();
            assert!((h.heading_deg - t).abs() < 0.5, "{t} -> {h:?}");
            assert!(h.confidence.unwrap() > 0.9);
        }
        // Two turns at once: the decoded heading is one of them, never the mean between them.
        let (l, r) = (m.target(140.0), m.target(40.0));
        let both: Vec<f32> = l.iter().zip(&r).map(|(a, b)| 0.55 * a + 0.45 * b).collect();
        let h = m.decode(&both).unwrap();
        assert!((h.heading_deg - 140.0).abs() < 1.0, "{h:?}");
        assert!(h.confidence.unwrap() < 0.6);
        // Bin 0 is the way on far to the left (heading 150).
        assert_eq!(m.bin_heading(0), 150.0);
        assert_eq!(m.heading_range(), (30.0, 150.0));
        assert!(m.decode(&[0.5; 3]).is_none());
        assert!(m.decode(&[f32::NAN; 25]).is_none());
    }

    /// The outputs for a mirrored picture map back to those of the mirrored heading, 180 - t,
    /// for every head.
    #[test]
    fn unmirror_maps_a_heading_to_its_mirror_for_every_head() {
        for head in [
            Head::Regression { range_deg: 60.0 },
            Head::Class3 { beta_deg: 15.0 },
            BINS25,
        ] {
            let m = HeadingMap::new(head);
            for t in [35.0, 70.0, 90.0, 101.0, 148.0] {
                let mut y = m.target(t);
                m.unmirror(&mut y);
                let want = m.target(180.0 - t);
                for (a, b) in y.iter().zip(&want) {
                    assert!((a - b).abs() < 1e-6, "{head:?} {t}: {y:?} vs {want:?}");
                }
            }
        }
    }

    #[test]
    fn class3_map_uses_beta() {
        let m = HeadingMap::new(Head::Class3 { beta_deg: 15.0 });
        assert_eq!(m.target(60.0), vec![1.0, 0.0, 0.0]);
        assert_eq!(m.target(95.0), vec![0.0, 1.0, 0.0]);
        assert_eq!(m.target(120.0), vec![0.0, 0.0, 1.0]);
        // Class 2: the way on beyond 90 + β (to the left).
        let h = m.decode(&[0.1, 0.2, 0.7]).unwrap();
        assert_eq!(h.heading_deg, 120.0);
        assert!((h.confidence.unwrap() - 0.7).abs() < 1e-6);
        assert_eq!(m.decode(&[0.8, 0.1, 0.1]).unwrap().heading_deg, 60.0);
    }

    #[test]
    fn legacy_fovs_read_as_the_crop_they_were_made_with() {
        assert_eq!(
            InputGeometry::legacy(55.41292953491211).crop,
            CropKind::CentreSquare
        );
        assert_eq!(InputGeometry::legacy(90.0).crop, CropKind::Pano);
        assert!((camera_vfov_deg() - 55.41).abs() < 0.01);
        let f = InputGeometry::full_frame(101, 101);
        assert!(f.focal_x_px() < f.focal_y_px());
    }
}
