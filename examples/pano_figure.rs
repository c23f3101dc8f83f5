//! Writes the figure of docs/DATASET.md: `cargo run --release --example pano_figure -- docs/img`.
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs/img".into()));
    std::fs::create_dir_all(&dir)?;
    let (fig, captions) = tello_yaw::dataset::bench::overview_figure(768)?;
    let path = dir.join("pano-overview.png");
    tello_yaw::dataset::source::save_png(&fig, &path)?;
    println!("{}", path.display());
    for c in captions {
        println!("{c}");
    }
    Ok(())
}
