//! Synthetic equirect test scenes (no real 360° footage is available to the tests): a box room with
//! coloured walls, a grid, floor/ceiling gradients and bright "doorways" at known longitudes; fine
//! stripes for the anti-aliasing test; a smooth periodic image for numeric comparisons.

use std::f64::consts::PI;

use super::{PanoError, RgbImage};

/// A bright rectangular opening given in angles, so its position in any view is known exactly.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Door {
    /// Longitude of the door's centre in degrees (+ = right of the equirect centre).
    pub lon_deg: f64,
    /// Half of the door's angular width in degrees.
    pub half_width_deg: f64,
    /// Latitude range (bottom, top) in degrees.
    pub lat_deg: (f64, f64),
}

impl Door {
    /// A door of the default size at `lon_deg`.
    pub fn at(lon_deg: f64) -> Self {
        Self {
            lon_deg,
            half_width_deg: 8.0,
            lat_deg: (-20.0, 25.0),
        }
    }
}

/// Brightness of a doorway: brighter than anything else in the room.
pub const DOOR_RGB: [u8; 3] = [255, 250, 230];

/// A box room around the camera: walls at `x = ±half_x`, `z = ±half_z` (metres), floor 1.2 m below,
/// ceiling 1.3 m above; +z is the heading (longitude 0), +x is to the right.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoomScene {
    pub half_x: f64,
    pub half_z: f64,
    pub doors: Vec<Door>,
    /// Grid line spacing on walls, floor and ceiling in metres (0 = no grid).
    pub grid_m: f64,
}

impl Default for RoomScene {
    /// A 4 m x 8 m room with one doorway straight ahead (longitude 0).
    fn default() -> Self {
        Self {
            half_x: 2.0,
            half_z: 4.0,
            doors: vec![Door::at(0.0)],
            grid_m: 0.5,
        }
    }
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn angle_diff_deg(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// Colour of the room seen along the direction (lon, lat) in radians.
fn room_colour(scene: &RoomScene, lon: f64, lat: f64) -> [u8; 3] {
    let (lon_d, lat_d) = (lon.to_degrees(), lat.to_degrees());
    for d in &scene.doors {
        if angle_diff_deg(lon_d, d.lon_deg).abs() <= d.half_width_deg
            && lat_d >= d.lat_deg.0
            && lat_d <= d.lat_deg.1
        {
            return DOOR_RGB;
        }
    }
    let dir = [lat.cos() * lon.sin(), lat.sin(), lat.cos() * lon.cos()];
    let (floor, ceil) = (-1.2, 1.3);
    let tx = if dir[0].abs() > 1e-12 {
        scene.half_x / dir[0].abs()
    } else {
        f64::INFINITY
    };
    let tz = if dir[2].abs() > 1e-12 {
        scene.half_z / dir[2].abs()
    } else {
        f64::INFINITY
    };
    let ty = if dir[1] > 1e-12 {
        ceil / dir[1]
    } else if dir[1] < -1e-12 {
        floor / dir[1]
    } else {
        f64::INFINITY
    };
    let t = tx.min(ty).min(tz);
    let p = [dir[0] * t, dir[1] * t, dir[2] * t];
    // Base colour and the two in-plane coordinates for the grid.
    let (base, a, b) = if t == ty {
        let dist = p[0].hypot(p[2]);
        let shade = (dist / 6.0).min(1.0);
        let c = if dir[1] < 0.0 {
            lerp([120.0, 90.0, 60.0], [40.0, 30.0, 20.0], shade) // floor: brown, darker far away
        } else {
            lerp([200.0, 200.0, 190.0], [90.0, 90.0, 100.0], shade) // ceiling: light grey
        };
        (c, p[0], p[2])
    } else if t == tz {
        let c = if dir[2] > 0.0 {
            [50.0, 80.0, 170.0]
        } else {
            [40.0, 140.0, 60.0]
        }; // front blue, back green
        (c, p[0], p[1])
    } else {
        let c = if dir[0] > 0.0 {
            [170.0, 50.0, 50.0]
        } else {
            [180.0, 160.0, 40.0]
        }; // right red, left yellow
        (c, p[2], p[1])
    };
    // Vertical gradient on walls: darker towards the floor.
    let g = 0.75 + 0.25 * ((p[1] - floor) / (ceil - floor)).clamp(0.0, 1.0);
    let mut c = [base[0] * g, base[1] * g, base[2] * g];
    if scene.grid_m > 0.0 {
        let near_line = |q: f64| {
            let r = (q / scene.grid_m).rem_euclid(1.0);
            r.min(1.0 - r) * scene.grid_m < 0.012
        };
        if near_line(a) || near_line(b) {
            c = [c[0] * 0.45, c[1] * 0.45, c[2] * 0.45];
        }
    }
    [c[0] as u8, c[1] as u8, c[2] as u8]
}

fn pixel_lon_lat(x: usize, y: usize, w: usize, h: usize) -> (f64, f64) {
    let lon = ((x as f64 + 0.5) / w as f64 - 0.5) * 2.0 * PI;
    let lat = (0.5 - (y as f64 + 0.5) / h as f64) * PI;
    (lon, lat)
}

fn check(w: usize, h: usize) -> Result<(), PanoError> {
    if w == 0 || h == 0 {
        return Err(PanoError::Empty {
            width: w,
            height: h,
        });
    }
    if w != 2 * h {
        return Err(PanoError::NotTwoToOne {
            width: w,
            height: h,
        });
    }
    Ok(())
}

/// Renders `scene` as a `2h x h` equirect image.
pub fn room(height: usize, scene: &RoomScene) -> Result<RgbImage, PanoError> {
    let (w, h) = (2 * height, height);
    check(w, h)?;
    RgbImage::from_fn(w, h, |x, y| {
        let (lon, lat) = pixel_lon_lat(x, y, w, h);
        room_colour(scene, lon, lat)
    })
}

/// Vertical stripes `period` pixels wide each (alternating `a`, `b`), `2h x h`.
pub fn stripes(
    height: usize,
    period: usize,
    a: [u8; 3],
    b: [u8; 3],
) -> Result<RgbImage, PanoError> {
    check(2 * height, height)?;
    let p = period.max(1);
    RgbImage::from_fn(2 * height, height, |x, _| {
        if (x / p).is_multiple_of(2) {
            a
        } else {
            b
        }
    })
}

/// A smooth image, periodic in longitude (continuous across the seam), with gentle gradients in all
/// three channels: good for numeric comparisons of resamplers.
pub fn smooth(height: usize) -> Result<RgbImage, PanoError> {
    let (w, h) = (2 * height, height);
    check(w, h)?;
    RgbImage::from_fn(w, h, |x, y| {
        let (lon, lat) = pixel_lon_lat(x, y, w, h);
        let r = 128.0 + 90.0 * (lon).cos() * lat.cos();
        let g = 128.0 + 90.0 * (2.0 * lon).sin() * lat.cos();
        let b = 128.0 + 110.0 * lat.sin();
        [r as u8, g as u8, b as u8]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn door_is_at_its_longitude() {
        let img = room(90, &RoomScene::default()).unwrap();
        // Centre of the equirect = longitude 0 = door.
        assert_eq!(img.get(90, 45), Some(DOOR_RGB));
        assert_ne!(img.get(0, 45), Some(DOOR_RGB));
        assert!(room(0, &RoomScene::default()).is_err());
    }
}
