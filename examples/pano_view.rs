//! One planar view of an equirect image, for comparisons with other tools (see
//! scripts/compare-py360convert.py):
//! `cargo run --release --example pano_view -- IN.png OUT.png YAW PITCH FOV SIZE [edge-centres] [raw]`
//! `edge-centres` selects py360convert's focal convention, `raw` disables the anti-aliasing pyramid.
use tello_yaw::pano::{FocalConvention, RayTable, ViewSpec};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 7 {
        anyhow::bail!("usage: pano_view IN OUT YAW PITCH FOV SIZE [edge-centres] [raw]");
    }
    let num = |i: usize| -> anyhow::Result<f64> { Ok(a[i].parse::<f64>()?) };
    let size: usize = a[6].parse()?;
    let focal = if a.iter().any(|s| s == "edge-centres") {
        FocalConvention::EdgeCentres
    } else {
        FocalConvention::PixelEdges
    };
    let spec = ViewSpec {
        fov_deg: num(5)?,
        width: size,
        height: size,
        pitch_deg: num(4)?,
        roll_deg: 0.0,
        focal,
    };
    let table = RayTable::new(&spec)?;
    let mut pano = tello_yaw::dataset::source::load_equirect(std::path::Path::new(&a[1]))?;
    let v = if a.iter().any(|s| s == "raw") {
        pano.view_unfiltered(&table, num(3)?)
    } else {
        pano.view(&table, num(3)?)
    };
    tello_yaw::dataset::source::save_png(&v, std::path::Path::new(&a[2]))?;
    Ok(())
}
