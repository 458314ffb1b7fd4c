//! Compiles `proto/gyrocal/results.proto` (gyrocal's own result messages) with protox: its
//! FileDescriptorSet, with the comments that describe each field, becomes the MCAP schema of
//! those channels, and prost generates the Rust types from the same descriptors.

fn main() {
    println!("cargo:rerun-if-changed=proto");
    let out = std::path::PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let fds = protox::Compiler::new(["proto"])
        .and_then(|mut c| {
            c.include_source_info(true)
                .include_imports(true)
                .open_file("gyrocal/results.proto")?;
            Ok(c.file_descriptor_set())
        })
        .unwrap_or_else(|e| panic!("proto/gyrocal/results.proto: {e}"));
    std::fs::write(
        out.join("gyrocal_results.bin"),
        prost::Message::encode_to_vec(&fds),
    )
    .expect("writing the descriptor set to OUT_DIR");
    prost_build::Config::new()
        .compile_fds(fds)
        .unwrap_or_else(|e| panic!("generating the result types: {e}"));
}
