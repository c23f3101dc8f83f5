//! `cargo run --release --example pano_bench`: prints the 360° view benchmark as JSON.
fn main() -> anyhow::Result<()> {
    let report = tello_yaw::dataset::bench::bench_views(&Default::default())?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
