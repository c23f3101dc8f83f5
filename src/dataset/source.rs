//! Reading equirect frames: stills through `image`, videos through FFmpeg (`ffmpeg-next`), decoded to
//! RGB24. Every error carries the file's path.

use std::path::{Path, PathBuf};

use ffmpeg_next as ffmpeg;

use super::DatasetError;
use crate::pano::{Panorama, RgbImage};

/// Still or video, decided by the file extension (`jpg`, `jpeg`, `png` = still; anything else is
/// handed to FFmpeg).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MediaType {
    Still,
    Video,
    /// A directory of equirect stills, taken in file-name order (e.g. `world record`'s sources).
    Sequence,
}

pub fn media_type(path: &Path) -> MediaType {
    if path.is_dir() {
        return MediaType::Sequence;
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "jpg" | "jpeg" | "png" => MediaType::Still,
        _ => MediaType::Video,
    }
}

/// Loads a still image as RGB8.
pub fn load_image(path: &Path) -> Result<RgbImage, DatasetError> {
    let bad = |reason: String| DatasetError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let reader = image::ImageReader::open(path)
        .map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let img = reader.decode().map_err(|e| bad(e.to_string()))?.to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    RgbImage::from_raw(w, h, img.into_raw()).map_err(|source| DatasetError::Pano {
        path: path.to_path_buf(),
        source,
    })
}

/// Loads a still and validates it as an equirect frame (non-empty, 2:1).
pub fn load_equirect(path: &Path) -> Result<Panorama, DatasetError> {
    let img = load_image(path)?;
    Panorama::new(img).map_err(|source| DatasetError::Pano {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes an RGB image as PNG.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<(), DatasetError> {
    let buf =
        image::RgbImage::from_raw(img.width() as u32, img.height() as u32, img.data().to_vec())
            .ok_or_else(|| DatasetError::Write {
                path: path.to_path_buf(),
                reason: "bad size".into(),
            })?;
    buf.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| DatasetError::Write {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
}

/// What reading one source produced.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrameStats {
    /// Frames decoded (videos) or 1 (stills).
    pub decoded: u64,
    /// Frames handed to the callback (every `step`-th).
    pub kept: u64,
    /// Packets or frames FFmpeg failed on (skipped).
    pub errors: u64,
}

/// Calls `f(frame_index, frame)` for every `step`-th frame of `path` (index 0, step, 2·step, ...),
/// at most `max_frames` times. A still is one frame with index 0. `f` returns `false` to stop early.
/// The frame size is checked to be 2:1 before anything is decoded.
pub fn for_each_frame(
    path: &Path,
    step: u64,
    max_frames: Option<u64>,
    mut f: impl FnMut(u64, RgbImage) -> bool,
) -> Result<FrameStats, DatasetError> {
    let step = step.max(1);
    if max_frames == Some(0) {
        return Ok(FrameStats::default());
    }
    match media_type(path) {
        MediaType::Still => {
            let p = load_equirect(path)?;
            f(0, p.into_source());
            Ok(FrameStats {
                decoded: 1,
                kept: 1,
                errors: 0,
            })
        }
        MediaType::Video => decode_video(path, step, max_frames, &mut f),
        MediaType::Sequence => sequence(path, step, max_frames, &mut f),
    }
}

/// Every `step`-th still of a directory, in file-name order; an unreadable or non-2:1 file is
/// counted in `errors` and skipped.
fn sequence(
    dir: &Path,
    step: u64,
    max_frames: Option<u64>,
    f: &mut dyn FnMut(u64, RgbImage) -> bool,
) -> Result<FrameStats, DatasetError> {
    let io = |source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && media_type(p) == MediaType::Still)
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::NoFrames {
            path: dir.to_path_buf(),
        });
    }
    let mut st = FrameStats::default();
    for (i, p) in files.iter().enumerate() {
        if !(i as u64).is_multiple_of(step) {
            continue;
        }
        if max_frames.is_some_and(|m| st.kept >= m) {
            break;
        }
        st.decoded += 1;
        match load_equirect(p) {
            Ok(pano) => {
                st.kept += 1;
                if !f(i as u64, pano.into_source()) {
                    break;
                }
            }
            Err(e) => {
                st.errors += 1;
                tracing::warn!(%e, "skipped a frame");
            }
        }
    }
    Ok(st)
}

fn decode_video(
    path: &Path,
    step: u64,
    max_frames: Option<u64>,
    f: &mut dyn FnMut(u64, RgbImage) -> bool,
) -> Result<FrameStats, DatasetError> {
    let p: PathBuf = path.to_path_buf();
    let bad = |reason: String| DatasetError::Video {
        path: p.clone(),
        reason,
    };
    if !path.exists() {
        return Err(DatasetError::Io {
            path: p.clone(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    ffmpeg::init().map_err(|e| bad(e.to_string()))?;
    ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Fatal);
    let mut ictx = ffmpeg::format::input(&path).map_err(|e| bad(e.to_string()))?;
    let stream = ictx
        .streams()
        .best(ffmpeg::media::Type::Video)
        .ok_or_else(|| bad("no video stream".into()))?;
    let index = stream.index();
    let ctx = ffmpeg::codec::context::Context::from_parameters(stream.parameters())
        .map_err(|e| bad(e.to_string()))?;
    let mut decoder = ctx.decoder().video().map_err(|e| bad(e.to_string()))?;
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    if w == 0 || h == 0 {
        return Err(DatasetError::Pano {
            path: p.clone(),
            source: crate::pano::PanoError::Empty {
                width: w,
                height: h,
            },
        });
    }
    if w != 2 * h {
        return Err(DatasetError::Pano {
            path: p.clone(),
            source: crate::pano::PanoError::NotTwoToOne {
                width: w,
                height: h,
            },
        });
    }
    let mut scaler = ffmpeg::software::scaling::Context::get(
        decoder.format(),
        decoder.width(),
        decoder.height(),
        ffmpeg::format::Pixel::RGB24,
        decoder.width(),
        decoder.height(),
        ffmpeg::software::scaling::Flags::BILINEAR,
    )
    .map_err(|e| bad(e.to_string()))?;

    let mut stats = FrameStats::default();
    let mut stop = false;
    let mut decoded = ffmpeg::util::frame::video::Video::empty();
    let mut rgb = ffmpeg::util::frame::video::Video::empty();
    let mut drain =
        |decoder: &mut ffmpeg::decoder::Video, stats: &mut FrameStats, stop: &mut bool| {
            while !*stop && decoder.receive_frame(&mut decoded).is_ok() {
                let idx = stats.decoded;
                stats.decoded += 1;
                if !idx.is_multiple_of(step) {
                    continue;
                }
                if decoded.width() as usize != w || decoded.height() as usize != h {
                    stats.errors += 1; // mid-stream size change: skip the frame
                    continue;
                }
                if scaler.run(&decoded, &mut rgb).is_err() {
                    stats.errors += 1;
                    continue;
                }
                let stride = rgb.stride(0);
                let data = rgb.data(0);
                let mut buf = Vec::with_capacity(3 * w * h);
                for y in 0..h {
                    let start = y * stride;
                    match data.get(start..start + 3 * w) {
                        Some(row) => buf.extend_from_slice(row),
                        None => break,
                    }
                }
                match RgbImage::from_raw(w, h, buf) {
                    Ok(img) => {
                        stats.kept += 1;
                        if !f(idx, img) || max_frames.is_some_and(|m| stats.kept >= m) {
                            *stop = true;
                        }
                    }
                    Err(_) => stats.errors += 1,
                }
            }
        };
    for (s, packet) in ictx.packets() {
        if stop {
            break;
        }
        if s.index() != index {
            continue;
        }
        if decoder.send_packet(&packet).is_err() {
            stats.errors += 1;
            continue;
        }
        drain(&mut decoder, &mut stats, &mut stop);
    }
    if !stop && decoder.send_eof().is_ok() {
        drain(&mut decoder, &mut stats, &mut stop);
    }
    if stats.kept == 0 {
        return Err(DatasetError::NoFrames { path: p });
    }
    Ok(stats)
}

#[cfg(test)]
mod sequence_tests {
    use super::*;

    #[test]
    fn a_directory_of_stills_is_a_frame_sequence_and_bad_files_are_skipped() {
        let dir = std::env::temp_dir().join(format!("tello-yaw-seq-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let img = crate::pano::testscene::smooth(64).unwrap();
        for name in ["f000.png", "f001.png", "f003.png"] {
            save_png(&img, &dir.join(name)).unwrap();
        }
        std::fs::write(dir.join("f002.png"), b"not a png").unwrap();
        std::fs::write(dir.join("notes.txt"), b"ignored").unwrap();
        assert_eq!(media_type(&dir), MediaType::Sequence);
        let mut seen = Vec::new();
        let st = for_each_frame(&dir, 1, None, |i, im| {
            seen.push((i, im.width()));
            true
        })
        .unwrap();
        assert_eq!(seen, vec![(0, 128), (1, 128), (3, 128)]);
        assert_eq!((st.decoded, st.kept, st.errors), (4, 3, 1));
        let mut every_other = 0;
        for_each_frame(&dir, 2, None, |_, _| {
            every_other += 1;
            true
        })
        .unwrap();
        assert_eq!(every_other, 1, "frames 0 and 2 taken, 2 is broken");
        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        assert!(for_each_frame(&empty, 1, None, |_, _| true).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }
}
