//! Borrowed image views (8-bit, 16-bit, and 16-bit as raw little- or big-endian bytes) and
//! the pixel access the detector's inner loops are generic over.

use super::SpotError;

/// Largest accepted width or height (pixels). Larger values are refused as
/// [`SpotError::ImageTooLarge`]: they are far beyond any camera and usually a corrupted header.
pub const MAX_DIMENSION: usize = 1 << 16;

/// How the pixels of an [`ImageView`] are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// One byte per pixel.
    U8,
    /// One native `u16` per pixel.
    U16,
    /// Two bytes per pixel, little-endian.
    U16Le,
    /// Two bytes per pixel, big-endian.
    U16Be,
}

impl PixelFormat {
    /// The largest value the format holds: 255 for 8 bits, 65535 for 16. It is the default
    /// saturation level (set `DetectOptions::saturation_dn` for 10- or 12-bit data in 16-bit
    /// words).
    pub fn full_scale(self) -> u16 {
        match self {
            PixelFormat::U8 => u8::MAX as u16,
            _ => u16::MAX,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) enum Data<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
    U16Le(&'a [u8]),
    U16Be(&'a [u8]),
}

/// A borrowed, validated image: `height` rows of `width` pixels, row `y` starting at element
/// `y * stride` (elements are pixels: bytes for 8-bit, 16-bit words, or byte pairs for the raw
/// byte formats). The buffer needs `stride * (height - 1) + width` elements; padding after the
/// last row is not required. Constructors check everything, so a view, once made, indexes its
/// buffer safely.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub(crate) data: Data<'a>,
    width: usize,
    height: usize,
    stride: usize,
}

/// Number of elements a `width x height` image with row stride `stride` needs, after checking
/// the dimensions.
pub(crate) fn required_elements(
    width: usize,
    height: usize,
    stride: usize,
) -> Result<usize, SpotError> {
    if width == 0 || height == 0 {
        return Err(SpotError::EmptyImage { width, height });
    }
    if width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(SpotError::ImageTooLarge {
            width,
            height,
            max: MAX_DIMENSION,
        });
    }
    if stride < width {
        return Err(SpotError::StrideTooSmall { stride, width });
    }
    stride
        .checked_mul(height - 1)
        .and_then(|n| n.checked_add(width))
        .ok_or(SpotError::SizeOverflow { stride, height })
}

fn check_len(len: usize, needed: usize, unit: &'static str) -> Result<(), SpotError> {
    if len < needed {
        return Err(SpotError::BufferTooShort { len, needed, unit });
    }
    Ok(())
}

impl<'a> ImageView<'a> {
    /// An 8-bit image; `stride` in bytes.
    pub fn new_u8(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, SpotError> {
        check_len(
            data.len(),
            required_elements(width, height, stride)?,
            "bytes",
        )?;
        Ok(ImageView {
            data: Data::U8(data),
            width,
            height,
            stride,
        })
    }

    /// A 16-bit image of native words; `stride` in words.
    pub fn new_u16(
        data: &'a [u16],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, SpotError> {
        check_len(
            data.len(),
            required_elements(width, height, stride)?,
            "u16 words",
        )?;
        Ok(ImageView {
            data: Data::U16(data),
            width,
            height,
            stride,
        })
    }

    /// A 16-bit image stored as raw bytes, little-endian (`U16Le`) or big-endian (`U16Be`)
    /// as `format` says; `stride` in pixels (byte pairs), so the buffer needs
    /// `2 * (stride * (height - 1) + width)` bytes. `format = U8` makes an 8-bit view.
    pub fn new_u16_bytes(
        data: &'a [u8],
        format: PixelFormat,
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, SpotError> {
        let pixels = required_elements(width, height, stride)?;
        let data = match format {
            PixelFormat::U8 => return Self::new_u8(data, width, height, stride),
            PixelFormat::U16 | PixelFormat::U16Le => Data::U16Le(data),
            PixelFormat::U16Be => Data::U16Be(data),
        };
        let bytes = pixels
            .checked_mul(2)
            .ok_or(SpotError::SizeOverflow { stride, height })?;
        let len = match data {
            Data::U16Le(d) | Data::U16Be(d) => d.len(),
            _ => 0,
        };
        check_len(len, bytes, "bytes")?;
        Ok(ImageView {
            data,
            width,
            height,
            stride,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Row stride in elements (pixels).
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// Storage format. Raw byte views report `U16Le` or `U16Be`.
    pub fn format(&self) -> PixelFormat {
        match self.data {
            Data::U8(_) => PixelFormat::U8,
            Data::U16(_) => PixelFormat::U16,
            Data::U16Le(_) => PixelFormat::U16Le,
            Data::U16Be(_) => PixelFormat::U16Be,
        }
    }

    /// The pixel at column `x`, row `y`, or `None` outside the image.
    pub fn get(&self, x: usize, y: usize) -> Option<u16> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = y * self.stride + x;
        Some(match self.data {
            Data::U8(d) => P8(d).at(i),
            Data::U16(d) => P16(d).at(i),
            Data::U16Le(d) => P16Le(d).at(i),
            Data::U16Be(d) => P16Be(d).at(i),
        })
    }
}

/// Pixels per block of the threshold scan.
pub(crate) const BLOCK: usize = 64;

/// Element access to a validated buffer; `i` is `y * stride + x`. Implementations are thin so
/// that the detector monomorphises to a simple loop per format.
pub(crate) trait Pixels: Copy {
    /// The pixel at element index `i`.
    fn at(self, i: usize) -> u16;
    /// The first of the blocks `from + k BLOCK` (the last one ending at `to`) holding a pixel
    /// above `thr`, or `to` when none does. The detector's hot loop: fixed-size blocks, so
    /// the test vectorises to a few saturating subtractions and ORs per block.
    fn skip_quiet(self, from: usize, to: usize, thr: u16) -> usize;
    /// Bit `k` set when the pixel at `from + k` exceeds `thr`, for `k < n <= 64`.
    fn mask_above(self, from: usize, n: usize, thr: u16) -> u64;
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct P8<'a>(pub(crate) &'a [u8]);
#[derive(Debug, Clone, Copy)]
pub(crate) struct P16<'a>(pub(crate) &'a [u16]);
#[derive(Debug, Clone, Copy)]
pub(crate) struct P16Le<'a>(pub(crate) &'a [u8]);
#[derive(Debug, Clone, Copy)]
pub(crate) struct P16Be<'a>(pub(crate) &'a [u8]);

impl Pixels for P8<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> u16 {
        self.0[i] as u16
    }
    #[inline(always)]
    fn skip_quiet(self, from: usize, to: usize, thr: u16) -> usize {
        let Ok(t) = u8::try_from(thr) else {
            return to;
        };
        let Some(seg) = self.0.get(from..to) else {
            return to;
        };
        let mut blocks = seg.chunks_exact(BLOCK);
        let mut x = from;
        for blk in &mut blocks {
            let Ok(blk): Result<&[u8; BLOCK], _> = blk.try_into() else {
                return x;
            };
            let mut acc = 0u8;
            for &p in blk {
                acc |= p.saturating_sub(t);
            }
            if acc != 0 {
                return x;
            }
            x += BLOCK;
        }
        if blocks.remainder().iter().any(|&p| p > t) {
            return x;
        }
        to
    }
    #[inline(always)]
    fn mask_above(self, from: usize, n: usize, thr: u16) -> u64 {
        let mut m = 0u64;
        for (k, &p) in self.0[from..from + n].iter().enumerate() {
            m |= ((p as u16 > thr) as u64) << k;
        }
        m
    }
}

impl Pixels for P16<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> u16 {
        self.0[i]
    }
    #[inline(always)]
    fn skip_quiet(self, from: usize, to: usize, thr: u16) -> usize {
        let Some(seg) = self.0.get(from..to) else {
            return to;
        };
        let mut blocks = seg.chunks_exact(BLOCK);
        let mut x = from;
        for blk in &mut blocks {
            let Ok(blk): Result<&[u16; BLOCK], _> = blk.try_into() else {
                return x;
            };
            let mut acc = 0u16;
            for &p in blk {
                acc |= p.saturating_sub(thr);
            }
            if acc != 0 {
                return x;
            }
            x += BLOCK;
        }
        if blocks.remainder().iter().any(|&p| p > thr) {
            return x;
        }
        to
    }
    #[inline(always)]
    fn mask_above(self, from: usize, n: usize, thr: u16) -> u64 {
        let mut m = 0u64;
        for (k, &p) in self.0[from..from + n].iter().enumerate() {
            m |= ((p > thr) as u64) << k;
        }
        m
    }
}

macro_rules! bytes_impl {
    ($t:ident, $conv:ident) => {
        impl Pixels for $t<'_> {
            #[inline(always)]
            fn at(self, i: usize) -> u16 {
                u16::$conv([self.0[2 * i], self.0[2 * i + 1]])
            }
            #[inline(always)]
            fn skip_quiet(self, from: usize, to: usize, thr: u16) -> usize {
                let Some(seg) = self.0.get(2 * from..2 * to) else {
                    return to;
                };
                let mut blocks = seg.chunks_exact(2 * BLOCK);
                let mut x = from;
                for blk in &mut blocks {
                    let Ok(blk): Result<&[u8; 2 * BLOCK], _> = blk.try_into() else {
                        return x;
                    };
                    let mut acc = 0u16;
                    for k in 0..BLOCK {
                        acc |= u16::$conv([blk[2 * k], blk[2 * k + 1]]).saturating_sub(thr);
                    }
                    if acc != 0 {
                        return x;
                    }
                    x += BLOCK;
                }
                if blocks
                    .remainder()
                    .chunks_exact(2)
                    .any(|p| u16::$conv([p[0], p[1]]) > thr)
                {
                    return x;
                }
                to
            }
            #[inline(always)]
            fn mask_above(self, from: usize, n: usize, thr: u16) -> u64 {
                let mut m = 0u64;
                for (k, p) in self.0[2 * from..2 * (from + n)].chunks_exact(2).enumerate() {
                    m |= ((u16::$conv([p[0], p[1]]) > thr) as u64) << k;
                }
                m
            }
        }
    };
}
bytes_impl!(P16Le, from_le_bytes);
bytes_impl!(P16Be, from_be_bytes);
