//! The chunk codecs, as the indexed reader runs them: each chunk's records decompressed in
//! place into a buffer of their decompressed size (which the index gives), nothing copied after.
//! Public so that a benchmark can time the codecs alone on a recording's chunks.

use mcap::McapError;

/// Checks a chunk's decompressed records against its CRC (`saved`; 0: none stored).
pub(crate) fn check_chunk_crc(records: &[u8], saved: u32) -> Result<(), McapError> {
    if saved == 0 {
        return Ok(());
    }
    let calculated = crc32fast::hash(records);
    if calculated != saved {
        return Err(McapError::BadChunkCrc { saved, calculated });
    }
    Ok(())
}

/// Decompresses chunks; keeps the zstd context from one chunk to the next.
#[derive(Default)]
pub struct ChunkDecompressor {
    /// Created at the first zstd chunk, then reused.
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

impl std::fmt::Debug for ChunkDecompressor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChunkDecompressor").finish_non_exhaustive()
    }
}

impl ChunkDecompressor {
    /// Decompresses the records `src` of a chunk compressed with `compression` (`zstd` or
    /// `lz4`) into `out`, which they must fill exactly. `lz4_checksums`: verify lz4 frames'
    /// content checksums (the reader skips them when the chunk's CRC covers the same bytes).
    pub fn decompress(
        &mut self,
        compression: &str,
        src: &[u8],
        out: &mut [u8],
        lz4_checksums: bool,
    ) -> Result<(), McapError> {
        match compression {
            "zstd" => self.unzstd(src, out),
            "lz4" => unlz4(src, out, lz4_checksums),
            other => Err(McapError::UnsupportedCompression(other.into())),
        }
    }

    fn unzstd(&mut self, src: &[u8], out: &mut [u8]) -> Result<(), McapError> {
        let d = match &mut self.zstd {
            Some(d) => d,
            None => self.zstd.insert(
                zstd::bulk::Decompressor::new()
                    .map_err(|e| McapError::DecompressionError(e.to_string()))?,
            ),
        };
        // At most `out.len()` bytes are written: a chunk whose frames hold more fails here.
        let n = d
            .decompress_to_buffer(src, out)
            .map_err(|e| McapError::DecompressionError(e.to_string()))?;
        if n != out.len() {
            return Err(McapError::DecompressionError(format!(
                "the chunk decompresses to {n} bytes, its index says {}",
                out.len()
            )));
        }
        Ok(())
    }
}

/// Decompresses the LZ4 frames of `src` into `out`, which they must fill exactly; input
/// after them is ignored, as the mcap crate's readers do. The frames' checksums are verified
/// only if `checksums`.
///
/// Through liblz4's frame API directly (the `lz4` crate's reader decompresses into a buffer of
/// its own and copies out of it, and always verifies the frames' checksums: together 40 % of
/// the reading time of an image stream); with `stableDst`, blocks decompress in place.
fn unlz4(src: &[u8], out: &mut [u8], checksums: bool) -> Result<(), McapError> {
    use lz4_sys::{
        LZ4F_VERSION, LZ4F_createDecompressionContext, LZ4F_decompress,
        LZ4F_freeDecompressionContext, LZ4F_getErrorName, LZ4F_isError, LZ4FDecompressOptions,
        LZ4FDecompressionContext,
    };
    fn failed(code: usize) -> Option<McapError> {
        // SAFETY: both take any code; the name is a static NUL-terminated string.
        (unsafe { LZ4F_isError(code) } != 0).then(|| {
            let name = unsafe { std::ffi::CStr::from_ptr(LZ4F_getErrorName(code)) };
            McapError::DecompressionError(format!("lz4: {}", name.to_string_lossy()))
        })
    }
    /// Frees the context however the function returns.
    struct Context(LZ4FDecompressionContext);
    impl Drop for Context {
        fn drop(&mut self) {
            // SAFETY: created by LZ4F_createDecompressionContext, freed once.
            unsafe { LZ4F_freeDecompressionContext(LZ4FDecompressionContext(self.0.0)) };
        }
    }
    let mut raw = LZ4FDecompressionContext(std::ptr::null_mut());
    // SAFETY: writes the new context's pointer into `raw`.
    let code = unsafe { LZ4F_createDecompressionContext(&mut raw, LZ4F_VERSION) };
    if let Some(e) = failed(code) {
        return Err(e);
    }
    let ctx = Context(raw);
    let options = LZ4FDecompressOptions {
        // `out` is written front to back and never moves: the last 64 KiB decompressed are
        // always right before where the next block goes.
        stable_dst: 1,
        // liblz4 1.10's `skipChecksums`, the field after `stableDst`.
        reserved: [u32::from(!checksums), 0, 0],
    };
    let (mut filled, mut read) = (0usize, 0usize);
    while filled < out.len() {
        let mut written = out.len() - filled;
        let mut taken = src.len() - read;
        // SAFETY: the pointers and sizes describe the unwritten part of `out` and the unread
        // part of `src`; liblz4 writes at most `written` bytes, reads at most `taken`, and
        // returns how many it did in both.
        let code = unsafe {
            LZ4F_decompress(
                LZ4FDecompressionContext(ctx.0.0),
                out[filled..].as_mut_ptr(),
                &mut written,
                src[read..].as_ptr(),
                &mut taken,
                &options,
            )
        };
        if let Some(e) = failed(code) {
            return Err(e);
        }
        filled += written;
        read += taken;
        if written == 0 && taken == 0 {
            return Err(McapError::DecompressionError(format!(
                "the chunk decompresses to {filled} bytes, its index says {}",
                out.len()
            )));
        }
    }
    Ok(())
}
