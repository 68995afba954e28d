//! Generates the towline.v1 code with the vendored protoc, so a fresh machine
//! needs no protoc installed.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // prost-build runs the protoc named by PROTOC.
    std::env::set_var("PROTOC", protoc);
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .codec_path("crate::codec::ArgumentCodec")
        .file_descriptor_set_path(out.join("towline_descriptor.bin"))
        // Packed grids decode as slices of the received buffer, not copies.
        .bytes(".towline.v1.Observation.grids")
        .bytes(".towline.v1.BatchState.grid_runs")
        .bytes(".towline.v1.EndedEpisode.final_grid_runs")
        .compile_protos(&["towline/v1/towline.proto"], &["."])?;
    println!("cargo:rerun-if-changed=towline/v1/towline.proto");
    Ok(())
}
