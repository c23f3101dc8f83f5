//! Training data from view sets (`crate::viewset`): flight-geometry pictures with
//! visible-target labels, held in memory, shuffled per epoch, with label-true augmentation.
//! Sets are split by their `split` field (recordings: by world seed hash; collected: train).

use std::path::PathBuf;
use std::sync::Arc;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::TrainError;
use crate::dataset::Batch;
use crate::model::arch::{HeadingMap, InputGeometry};
use crate::model::contract::Normalisation;
use crate::viewset::{find_view_sets, FlightAugment, ViewSet};

/// All view sets of a run.
#[derive(Debug)]
pub struct ViewData {
    sets: Vec<ViewSet>,
    names: Vec<Arc<str>>,
    /// (set, picture) of each subset.
    pub train: Vec<(usize, usize)>,
    /// See `train`.
    pub val: Vec<(usize, usize)>,
    /// See `train`.
    pub test: Vec<(usize, usize)>,
    /// The heading map of the network being trained (labels -> targets).
    pub map: HeadingMap,
    /// FOV of the pictures.
    pub view_fov_deg: f32,
    /// The pictures' geometry (every set's, and the network's).
    pub geometry: InputGeometry,
    /// Input normalisation.
    pub norm: Normalisation,
    /// How far along the route the labels' visible target lies, cm (every set's).
    pub target_range_cm: f32,
}

impl ViewData {
    /// Loads every view set found in `dirs` (each a set or a directory of sets).
    /// Every set must hold pictures of `geometry` (the network's input): one made for
    /// another is refused.
    pub fn load(
        dirs: &[PathBuf],
        map: HeadingMap,
        geometry: InputGeometry,
        norm: Normalisation,
    ) -> Result<ViewData, TrainError> {
        let mut sets: Vec<ViewSet> = Vec::new();
        let mut names = Vec::new();
        for d in dirs {
            let found = find_view_sets(d);
            if found.is_empty() {
                return Err(TrainError::Config(format!(
                    "{} holds no view set",
                    d.display()
                )));
            }
            for p in found {
                let s = ViewSet::load(&p).map_err(|source| TrainError::Views {
                    path: p.clone(),
                    source,
                })?;
                let g = s.meta.geometry();
                if !g.same_picture(&geometry) {
                    return Err(TrainError::Config(format!(
                        "{}: pictures at {} but the network takes {}; record view sets for it \
                         with `world record --geometry flight --arch ...`",
                        p.display(),
                        g.describe(),
                        geometry.describe()
                    )));
                }
                if let Some(first) = sets.first() {
                    let (a, b) = (first.meta.target_range_cm, s.meta.target_range_cm);
                    if (a - b).abs() > 1e-3 {
                        return Err(TrainError::Config(format!(
                            "{}: labels with the target up to {b} cm along the route, but {} \
                             has {a} cm; train on sets of one label range \
                             (`world record --target-range`, `sim-eval --target-range`)",
                            p.display(),
                            names.first().map_or("the first set", |n: &Arc<str>| n),
                        )));
                    }
                }
                names.push(Arc::from(p.display().to_string().as_str()));
                sets.push(s);
            }
        }
        let target_range_cm = sets
            .first()
            .map_or(crate::viewset::TARGET_RANGE_CM, |s| s.meta.target_range_cm);
        let mut out = ViewData {
            target_range_cm,
            sets,
            names,
            train: Vec::new(),
            val: Vec::new(),
            test: Vec::new(),
            map,
            view_fov_deg: geometry.view_fov_deg as f32,
            geometry,
            norm,
        };
        for (i, s) in out.sets.iter().enumerate() {
            let list = match s.meta.split.as_str() {
                "test" => &mut out.test,
                "val" => &mut out.val,
                _ => &mut out.train,
            };
            list.extend((0..s.len()).map(|k| (i, k)));
        }
        if out.val.is_empty() {
            // No val sets: hold out every tenth train set.
            let held: Vec<usize> = (0..out.sets.len())
                .filter(|i| i % 10 == 9 && out.sets[*i].meta.split == "train")
                .collect();
            out.train.retain(|(i, _)| !held.contains(i));
            for i in held {
                out.val.extend((0..out.sets[i].len()).map(|k| (i, k)));
            }
        }
        // A fixed order that mixes sets, so that a capped validation pass sees many worlds.
        let mut r = ChaCha8Rng::seed_from_u64(0x7A1);
        out.val.shuffle(&mut r);
        if out.train.is_empty() {
            return Err(TrainError::Config(
                "the view sets hold no train pictures".into(),
            ));
        }
        Ok(out)
    }

    /// Number of sets.
    pub fn sets(&self) -> usize {
        self.sets.len()
    }

    /// The normalised label of a bearing: the heading `90 - bearing` through the heading
    /// map's regression target (`(t - 90) / range`, clipped to [-1, 1]).
    pub fn label(&self, bearing_deg: f32) -> f32 {
        self.map.regression_target(90.0 - f64::from(bearing_deg))
    }

    /// One batch of the given pictures, augmented with `aug` and `rng`.
    pub fn batch(
        &self,
        items: &[(usize, usize)],
        aug: FlightAugment,
        rng: &mut ChaCha8Rng,
    ) -> Option<Batch> {
        let mut data = Vec::new();
        let mut labels = Vec::new();
        let mut theta = Vec::new();
        let mut ids = Vec::new();
        let (w, h) = (self.geometry.width, self.geometry.height);
        for &(si, k) in items {
            let set = self.sets.get(si)?;
            let (Some(px), Some(rec)) = (set.picture(k), set.meta.records.get(k)) else {
                continue;
            };
            // A stack of pictures is one tall picture here: the mirror and the photometric
            // changes apply to all of them alike.
            let mut img = px.to_vec();
            let b = aug.apply(&mut img, w, rec.bearing_deg, rng);
            for frame in img.chunks_exact(w * h * 3) {
                for c in 0..3 {
                    data.extend(
                        frame
                            .iter()
                            .skip(c)
                            .step_by(3)
                            .map(|&v| self.norm.apply(f32::from(v))),
                    );
                }
            }
            let y = self.label(b);
            labels.push(y);
            theta.push(self.map.heading_of_target(y) as f32);
            ids.push(self.names[si].clone());
        }
        if labels.is_empty() {
            return None;
        }
        Some(Batch {
            n: labels.len(),
            c: self.geometry.channels(),
            h,
            w,
            data,
            labels,
            theta_deg: theta,
            scenarios: ids.clone(),
            source_ids: ids,
        })
    }

    /// The training batches of one epoch, shuffled by `(seed, epoch)`.
    pub fn epoch<'a>(
        &'a self,
        seed: u64,
        epoch: u64,
        batch: usize,
        aug: FlightAugment,
    ) -> impl Iterator<Item = Batch> + 'a {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut order = self.train.clone();
        order.shuffle(&mut rng);
        let chunks: Vec<Vec<(usize, usize)>> =
            order.chunks(batch.max(1)).map(<[_]>::to_vec).collect();
        chunks
            .into_iter()
            .filter_map(move |c| self.batch(&c, aug, &mut rng))
    }

    /// Batches of 32 over `items`, not augmented, in order.
    pub fn fixed<'a>(
        &'a self,
        items: &'a [(usize, usize)],
        max: usize,
    ) -> impl Iterator<Item = Batch> + 'a {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let n = items.len().min(max);
        items[..n]
            .chunks(32)
            .filter_map(move |c| self.batch(c, FlightAugment::OFF, &mut rng))
    }
}
