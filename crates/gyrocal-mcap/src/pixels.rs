//! Image validation and conversion to the grey images gyrocal measures spots on.
//!
//! Raw images: `mono8`/`8UC1` and `mono16`/`16UC1` are used as they are; `rgb8`, `bgr8`,
//! `rgba8` and `bgra8` are converted to an 8-bit grey level with the ITU-R BT.601 luma weights
//! `Y = 0.299 R + 0.587 G + 0.114 B` (rounded; alpha ignored). Every other encoding (Bayer,
//! YUV, float) is rejected with [`ImageError::UnsupportedEncoding`].
//!
//! Compressed images: PNG and JPEG through the `image` crate, with size limits checked on the
//! header before any pixel is allocated. Grey PNGs stay 8 or 16 bit; colour ones are converted
//! with the same weights (16-bit colour to 16-bit grey).

use std::io::Cursor;

use crate::error::ImageError;
use crate::types::{CompressedImage, Decoded, Header, Image};

/// Limits on the images that are decompressed, so that a corrupt or hostile header cannot make
/// the decoder allocate without bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest width accepted (pixels).
    pub max_width: u32,
    /// Largest height accepted (pixels).
    pub max_height: u32,
    /// Largest total allocation of the decoder (bytes).
    pub max_alloc_bytes: u64,
}

impl Default for DecodeLimits {
    /// 16384 x 16384 pixels, 512 MiB.
    fn default() -> Self {
        Self {
            max_width: 16384,
            max_height: 16384,
            max_alloc_bytes: 512 << 20,
        }
    }
}

/// A grey image, row-major without padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GreyImage {
    /// 8 bits per pixel.
    Mono8 {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// `width * height` pixels.
        pixels: Vec<u8>,
    },
    /// 16 bits per pixel.
    Mono16 {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// `width * height` pixels.
        pixels: Vec<u16>,
    },
}

impl GreyImage {
    /// Columns.
    pub fn width(&self) -> u32 {
        match self {
            GreyImage::Mono8 { width, .. } | GreyImage::Mono16 { width, .. } => *width,
        }
    }

    /// Rows.
    pub fn height(&self) -> u32 {
        match self {
            GreyImage::Mono8 { height, .. } | GreyImage::Mono16 { height, .. } => *height,
        }
    }

    /// 8 or 16.
    pub fn bit_depth(&self) -> u32 {
        match self {
            GreyImage::Mono8 { .. } => 8,
            GreyImage::Mono16 { .. } => 16,
        }
    }

    /// The image as the core's borrowed view, for spot detection.
    pub fn view(&self) -> Result<gyrocal_core::spot::ImageView<'_>, gyrocal_core::spot::SpotError> {
        use gyrocal_core::spot::ImageView;
        let (w, h) = (self.width() as usize, self.height() as usize);
        match self {
            GreyImage::Mono8 { pixels, .. } => ImageView::new_u8(pixels, w, h, w),
            GreyImage::Mono16 { pixels, .. } => ImageView::new_u16(pixels, w, h, w),
        }
    }

    /// The pixel at column `x`, row `y`, or `None` outside the image.
    pub fn get(&self, x: u32, y: u32) -> Option<u16> {
        if x >= self.width() || y >= self.height() {
            return None;
        }
        let i = y as usize * self.width() as usize + x as usize;
        match self {
            GreyImage::Mono8 { pixels, .. } => pixels.get(i).map(|&p| u16::from(p)),
            GreyImage::Mono16 { pixels, .. } => pixels.get(i).copied(),
        }
    }
}

impl Decoded {
    /// An image message's pixels as the spot detector reads them: a grey raw image in place
    /// (its pixels where the message holds them, no copy; [`Image::view`]), any other image
    /// converted to grey into `converted`, which the view then borrows.
    pub fn spot_view<'a>(
        &'a self,
        limits: &DecodeLimits,
        converted: &'a mut Option<GreyImage>,
    ) -> Result<gyrocal_core::spot::ImageView<'a>, ImageError> {
        let grey = match self {
            Decoded::Image(img) => match img.view()? {
                Some(view) => return Ok(view),
                None => img.to_grey()?,
            },
            Decoded::CompressedImage(img) => img.to_grey(limits)?,
            Decoded::Imu(_) => return Err(ImageError::NotAnImage("Imu")),
            Decoded::CameraInfo(_) => return Err(ImageError::NotAnImage("CameraInfo")),
        };
        converted
            .insert(grey)
            .view()
            .map_err(|e| ImageError::Unmeasurable(e.to_string()))
    }
}

/// Bytes per pixel of the pixel encodings this module knows (ROS `sensor_msgs/image_encodings`
/// and Foxglove names), `None` for the others.
pub fn bytes_per_pixel(encoding: &str) -> Option<u32> {
    Some(match encoding {
        "mono8" | "8UC1" | "8SC1" | "bayer_rggb8" | "bayer_bggr8" | "bayer_gbrg8"
        | "bayer_grbg8" => 1,
        "mono16" | "16UC1" | "16SC1" | "8UC2" | "yuv422" | "uyvy" | "yuv422_yuy2" | "yuyv"
        | "bayer_rggb16" | "bayer_bggr16" | "bayer_gbrg16" | "bayer_grbg16" => 2,
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" | "32FC1" | "32SC1" => 4,
        "rgb16" | "bgr16" | "16UC3" => 6,
        "rgba16" | "bgra16" | "16UC4" | "64FC1" => 8,
        _ => return None,
    })
}

fn luma(r: u32, g: u32, b: u32) -> u32 {
    (299 * r + 587 * g + 114 * b + 500) / 1000
}

impl Image {
    /// Checks that `step` holds a row of pixels (for the known encodings) and that `data`
    /// holds `step * height` bytes.
    pub fn validate(&self) -> Result<(), ImageError> {
        if let Some(bpp) = bytes_per_pixel(&self.encoding)
            && u64::from(self.step) < u64::from(self.width) * u64::from(bpp)
        {
            return Err(ImageError::StepTooSmall {
                step: self.step,
                width: self.width,
                bytes_per_pixel: bpp,
                encoding: self.encoding.clone(),
            });
        }
        let needed = u64::from(self.step) * u64::from(self.height);
        if (self.data.len() as u64) < needed {
            return Err(ImageError::DataTooShort {
                len: self.data.len(),
                step: self.step,
                height: self.height,
                needed,
            });
        }
        Ok(())
    }

    /// An 8-bit grey image (`mono8`, no row padding). `pixels` must hold `width * height`.
    pub fn mono8(
        header: Header,
        width: u32,
        height: u32,
        pixels: Vec<u8>,
    ) -> Result<Self, ImageError> {
        let img = Image {
            header,
            height,
            width,
            encoding: "mono8".into(),
            is_bigendian: false,
            step: width,
            data: pixels.into(),
        };
        img.validate_exact()?;
        Ok(img)
    }

    /// A 16-bit grey image (`mono16`, little-endian, no row padding).
    pub fn mono16(
        header: Header,
        width: u32,
        height: u32,
        pixels: &[u16],
    ) -> Result<Self, ImageError> {
        let step = width.checked_mul(2).ok_or(ImageError::StepTooSmall {
            step: u32::MAX,
            width,
            bytes_per_pixel: 2,
            encoding: "mono16".into(),
        })?;
        let img = Image {
            header,
            height,
            width,
            encoding: "mono16".into(),
            is_bigendian: false,
            step,
            data: pixels
                .iter()
                .flat_map(|p| p.to_le_bytes())
                .collect::<Vec<u8>>()
                .into(),
        };
        img.validate_exact()?;
        Ok(img)
    }

    /// The raw image of a grey image (`mono8` or little-endian `mono16`).
    pub fn from_grey(header: Header, grey: &GreyImage) -> Result<Self, ImageError> {
        match grey {
            GreyImage::Mono8 {
                width,
                height,
                pixels,
            } => Image::mono8(header, *width, *height, pixels.clone()),
            GreyImage::Mono16 {
                width,
                height,
                pixels,
            } => Image::mono16(header, *width, *height, pixels),
        }
    }

    fn validate_exact(&self) -> Result<(), ImageError> {
        self.validate()?;
        let needed = u64::from(self.step) * u64::from(self.height);
        if self.data.len() as u64 != needed {
            return Err(ImageError::Encode(format!(
                "{} bytes of pixels for a {} x {} {} image that needs {needed}",
                self.data.len(),
                self.width,
                self.height,
                self.encoding
            )));
        }
        Ok(())
    }

    /// Width, height and step after [`Image::validate`], refusing an image without pixels.
    fn dimensions(&self) -> Result<(usize, usize, usize), ImageError> {
        self.validate()?;
        if self.width == 0 || self.height == 0 {
            return Err(ImageError::Empty {
                width: self.width,
                height: self.height,
            });
        }
        let (w, h, step) = (
            self.width as usize,
            self.height as usize,
            self.step as usize,
        );
        Ok((w, h, step))
    }

    /// The image as the core's borrowed view, for spot detection in place (no copy of its
    /// pixels), when the detector reads its encoding as it is: `mono8`/`8UC1`, and
    /// `mono16`/`16UC1` in either byte order with rows a whole number of pixels apart. `None`
    /// for the others, which [`Image::to_grey`] converts.
    pub fn view(&self) -> Result<Option<gyrocal_core::spot::ImageView<'_>>, ImageError> {
        use gyrocal_core::spot::{ImageView, PixelFormat};
        let (w, h, step) = self.dimensions()?;
        let view = match self.encoding.as_str() {
            "mono8" | "8UC1" => ImageView::new_u8(&self.data, w, h, step),
            "mono16" | "16UC1" if step % 2 == 0 => {
                let format = if self.is_bigendian {
                    PixelFormat::U16Be
                } else {
                    PixelFormat::U16Le
                };
                ImageView::new_u16_bytes(&self.data, format, w, h, step / 2)
            }
            _ => return Ok(None),
        };
        view.map(Some)
            .map_err(|e| ImageError::Unmeasurable(e.to_string()))
    }

    /// Converts to a grey image (see the module documentation for the encodings).
    pub fn to_grey(&self) -> Result<GreyImage, ImageError> {
        let (w, h, step) = self.dimensions()?;
        // validate() guarantees step * height <= data.len() and step >= width * bpp, so every
        // row slice below is in bounds and the output is no larger than the input.
        let rows = || (0..h).map(move |y| &self.data[y * step..y * step + step]);
        let colour = |bpp: usize, ri: usize, gi: usize, bi: usize| {
            let mut pixels = Vec::with_capacity(w * h);
            for row in rows() {
                for px in row[..w * bpp].chunks_exact(bpp) {
                    let y = luma(u32::from(px[ri]), u32::from(px[gi]), u32::from(px[bi]));
                    pixels.push(y as u8);
                }
            }
            GreyImage::Mono8 {
                width: self.width,
                height: self.height,
                pixels,
            }
        };
        Ok(match self.encoding.as_str() {
            "mono8" | "8UC1" => {
                let mut pixels = Vec::with_capacity(w * h);
                for row in rows() {
                    pixels.extend_from_slice(&row[..w]);
                }
                GreyImage::Mono8 {
                    width: self.width,
                    height: self.height,
                    pixels,
                }
            }
            "mono16" | "16UC1" => {
                let mut pixels = Vec::with_capacity(w * h);
                for row in rows() {
                    for px in row[..2 * w].chunks_exact(2) {
                        let b = [px[0], px[1]];
                        pixels.push(if self.is_bigendian {
                            u16::from_be_bytes(b)
                        } else {
                            u16::from_le_bytes(b)
                        });
                    }
                }
                GreyImage::Mono16 {
                    width: self.width,
                    height: self.height,
                    pixels,
                }
            }
            "rgb8" => colour(3, 0, 1, 2),
            "bgr8" => colour(3, 2, 1, 0),
            "rgba8" => colour(4, 0, 1, 2),
            "bgra8" => colour(4, 2, 1, 0),
            other => return Err(ImageError::UnsupportedEncoding(other.to_owned())),
        })
    }
}

/// The `image` format named by a compressed image's `format` string (`png`, `jpeg`, or a ROS
/// image_transport string such as `mono8; jpeg compressed mono8`); by the payload's signature
/// when the string is empty.
fn compressed_format(
    format: &str,
    data: &[u8],
) -> Result<(image::ImageFormat, &'static str), ImageError> {
    let f = format.to_ascii_lowercase();
    if f.contains("compresseddepth") {
        return Err(ImageError::UnsupportedFormat(format.to_owned()));
    }
    if f.contains("png") {
        return Ok((image::ImageFormat::Png, "png"));
    }
    if f.contains("jpeg") || f.contains("jpg") {
        return Ok((image::ImageFormat::Jpeg, "jpeg"));
    }
    if f.trim().is_empty() {
        if data.starts_with(b"\x89PNG\r\n\x1a\n") {
            return Ok((image::ImageFormat::Png, "png"));
        }
        if data.starts_with(&[0xff, 0xd8, 0xff]) {
            return Ok((image::ImageFormat::Jpeg, "jpeg"));
        }
    }
    Err(ImageError::UnsupportedFormat(format.to_owned()))
}

/// Width and height from a PNG's header chunk (`IHDR`, which must come first), if `data` starts
/// with one.
fn png_dimensions(data: &[u8]) -> Option<(u32, u32)> {
    let be = |i: usize| Some(u32::from_be_bytes(data.get(i..i + 4)?.try_into().ok()?));
    (data.starts_with(b"\x89PNG\r\n\x1a\n") && data.get(12..16)? == b"IHDR")
        .then(|| Some((be(16)?, be(20)?)))
        .flatten()
}

impl CompressedImage {
    /// Decompresses (PNG or JPEG) to a grey image, within `limits`.
    pub fn to_grey(&self, limits: &DecodeLimits) -> Result<GreyImage, ImageError> {
        let (fmt, name) = compressed_format(&self.format, &self.data)?;
        let not_decodable = |e: image::ImageError| ImageError::NotDecodable {
            format: name.to_owned(),
            reason: e.to_string().trim().to_owned(),
        };
        // A PNG's size is in its first chunk: read it here, because the decoder refuses an
        // absurd one only as "memory limit exceeded", without the dimensions.
        let (width, height) = match png_dimensions(&self.data) {
            Some(d) if fmt == image::ImageFormat::Png => d,
            _ => image::ImageReader::with_format(Cursor::new(&self.data), fmt)
                .into_dimensions()
                .map_err(not_decodable)?,
        };
        if width > limits.max_width || height > limits.max_height {
            return Err(ImageError::TooLarge {
                width,
                height,
                max_width: limits.max_width,
                max_height: limits.max_height,
            });
        }
        let mut reader = image::ImageReader::with_format(Cursor::new(&self.data), fmt);
        let mut l = image::Limits::default();
        l.max_image_width = Some(limits.max_width);
        l.max_image_height = Some(limits.max_height);
        l.max_alloc = Some(limits.max_alloc_bytes);
        reader.limits(l);
        let img = reader.decode().map_err(not_decodable)?;
        let (w, h) = (img.width(), img.height());
        use image::DynamicImage as D;
        Ok(match img {
            D::ImageLuma8(b) => GreyImage::Mono8 {
                width: w,
                height: h,
                pixels: b.into_raw(),
            },
            D::ImageLuma16(b) => GreyImage::Mono16 {
                width: w,
                height: h,
                pixels: b.into_raw(),
            },
            D::ImageLumaA8(b) => GreyImage::Mono8 {
                width: w,
                height: h,
                pixels: b.pixels().map(|p| p.0[0]).collect(),
            },
            D::ImageLumaA16(b) => GreyImage::Mono16 {
                width: w,
                height: h,
                pixels: b.pixels().map(|p| p.0[0]).collect(),
            },
            D::ImageRgb16(_) | D::ImageRgba16(_) => {
                let b = img.to_rgb16();
                GreyImage::Mono16 {
                    width: w,
                    height: h,
                    pixels: b
                        .pixels()
                        .map(|p| {
                            luma(u32::from(p.0[0]), u32::from(p.0[1]), u32::from(p.0[2])) as u16
                        })
                        .collect(),
                }
            }
            other => {
                let b = other.to_rgb8();
                GreyImage::Mono8 {
                    width: w,
                    height: h,
                    pixels: b
                        .pixels()
                        .map(|p| {
                            luma(u32::from(p.0[0]), u32::from(p.0[1]), u32::from(p.0[2])) as u8
                        })
                        .collect(),
                }
            }
        })
    }

    /// A PNG-compressed image of a grey image (format `png`; 8 or 16 bit grey PNG).
    pub fn png_from_grey(header: Header, grey: &GreyImage) -> Result<Self, ImageError> {
        let mut out = Vec::new();
        let enc = image::codecs::png::PngEncoder::new(&mut out);
        let bad = || ImageError::Encode("pixel count does not match width * height".into());
        let result = match grey {
            GreyImage::Mono8 {
                width,
                height,
                pixels,
            } => image::GrayImage::from_raw(*width, *height, pixels.clone())
                .ok_or_else(bad)?
                .write_with_encoder(enc),
            GreyImage::Mono16 {
                width,
                height,
                pixels,
            } => image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
                *width,
                *height,
                pixels.clone(),
            )
            .ok_or_else(bad)?
            .write_with_encoder(enc),
        };
        result.map_err(|e| ImageError::Encode(e.to_string()))?;
        Ok(CompressedImage {
            header,
            format: "png".into(),
            data: out.into(),
        })
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn grey_raw_images_are_viewed_in_place_with_their_step_and_byte_order() {
        let header = Header::default();
        // mono8 with 2 bytes of padding per row; mono16 big-endian with padding; rgb8 is
        // converted instead.
        let mono8 = Image {
            header: header.clone(),
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: false,
            step: 5,
            data: vec![1, 2, 3, 0xee, 0xee, 4, 5, 6, 0xee, 0xee].into(),
        };
        let mono16 = Image {
            header: header.clone(),
            height: 2,
            width: 2,
            encoding: "16UC1".into(),
            is_bigendian: true,
            step: 6,
            data: vec![1, 0, 0, 2, 0xee, 0xee, 0, 3, 4, 0, 0xee, 0xee].into(),
        };
        for img in [&mono8, &mono16] {
            let view = img.view().unwrap().expect("viewed in place");
            let grey = img.to_grey().unwrap();
            for y in 0..img.height {
                for x in 0..img.width {
                    assert_eq!(view.get(x as usize, y as usize), grey.get(x, y), "{img:?}");
                }
            }
        }
        assert_eq!(mono16.view().unwrap().unwrap().get(1, 1), Some(0x0400));
        let rgb = Image {
            encoding: "rgb8".into(),
            step: 9,
            data: vec![9; 18].into(),
            ..mono8.clone()
        };
        assert!(rgb.view().unwrap().is_none());
        // An odd step of 16-bit pixels is not a whole number of pixels: converted.
        let odd = Image {
            step: 5,
            data: vec![0; 10].into(),
            is_bigendian: false,
            ..mono16.clone()
        };
        assert!(odd.view().unwrap().is_none());
        let short = Image {
            data: vec![1, 2].into(),
            ..mono8
        };
        assert!(matches!(short.view(), Err(ImageError::DataTooShort { .. })));
    }

    use super::*;

    #[test]
    fn raw_conversions() {
        let h = Header::default();
        let img = Image::mono8(h.clone(), 2, 2, vec![1, 2, 3, 4]).unwrap();
        assert_eq!(img.to_grey().unwrap().get(1, 1), Some(4));
        let img = Image::mono16(h.clone(), 2, 1, &[1000, 65535]).unwrap();
        assert_eq!(img.step, 4);
        let g = img.to_grey().unwrap();
        assert_eq!((g.bit_depth(), g.get(1, 0)), (16, Some(65535)));
        // Big-endian mono16 with a padded row.
        let img = Image {
            encoding: "mono16".into(),
            is_bigendian: true,
            width: 1,
            height: 2,
            step: 3,
            data: vec![0x01, 0x02, 0xee, 0x03, 0x04, 0xee].into(),
            ..Default::default()
        };
        assert_eq!(
            img.to_grey().unwrap(),
            GreyImage::Mono16 {
                width: 1,
                height: 2,
                pixels: vec![0x0102, 0x0304]
            }
        );
        let img = Image {
            encoding: "bgr8".into(),
            width: 2,
            height: 1,
            step: 6,
            data: vec![0, 0, 255, 255, 255, 255].into(),
            ..Default::default()
        };
        assert_eq!(
            img.to_grey().unwrap(),
            GreyImage::Mono8 {
                width: 2,
                height: 1,
                pixels: vec![76, 255]
            }
        );
        let img = Image {
            encoding: "bayer_rggb8".into(),
            width: 1,
            height: 1,
            step: 1,
            data: vec![0].into(),
            ..Default::default()
        };
        assert!(matches!(
            img.to_grey(),
            Err(ImageError::UnsupportedEncoding(_))
        ));
    }

    #[test]
    fn inconsistent_images_are_rejected() {
        let img = Image {
            encoding: "rgb8".into(),
            width: 640,
            height: 480,
            step: 1920,
            data: vec![0; 30].into(),
            ..Default::default()
        };
        assert!(matches!(
            img.validate(),
            Err(ImageError::DataTooShort { needed: 921600, .. })
        ));
        let img = Image {
            encoding: "mono16".into(),
            width: 10,
            height: 1,
            step: 10,
            data: vec![0; 10].into(),
            ..Default::default()
        };
        assert!(matches!(
            img.validate(),
            Err(ImageError::StepTooSmall { .. })
        ));
        // Absurd dimensions fail validation without allocating.
        let img = Image {
            encoding: "mono8".into(),
            width: u32::MAX,
            height: u32::MAX,
            step: u32::MAX,
            data: vec![].into(),
            ..Default::default()
        };
        assert!(img.to_grey().is_err());
        assert!(Image::mono8(Header::default(), 3, 3, vec![0; 8]).is_err());
    }

    #[test]
    fn png_round_trip_and_bad_payloads() {
        let grey = GreyImage::Mono16 {
            width: 3,
            height: 2,
            pixels: vec![0, 1, 2, 300, 40000, 65535],
        };
        let c = CompressedImage::png_from_grey(Header::default(), &grey).unwrap();
        assert_eq!(c.to_grey(&DecodeLimits::default()).unwrap(), grey);
        let grey8 = GreyImage::Mono8 {
            width: 2,
            height: 2,
            pixels: vec![0, 10, 20, 255],
        };
        let c8 = CompressedImage::png_from_grey(Header::default(), &grey8).unwrap();
        assert_eq!(c8.to_grey(&DecodeLimits::default()).unwrap(), grey8);
        // Too large for the limits: rejected from the header.
        let small = DecodeLimits {
            max_width: 2,
            ..Default::default()
        };
        assert!(matches!(
            c.to_grey(&small),
            Err(ImageError::TooLarge { width: 3, .. })
        ));
        let bad = CompressedImage {
            format: "jpeg".into(),
            data: b"jpegjpegjp".to_vec().into(),
            ..Default::default()
        };
        assert!(matches!(
            bad.to_grey(&DecodeLimits::default()),
            Err(ImageError::NotDecodable { .. })
        ));
        let webp = CompressedImage {
            format: "webp".into(),
            data: vec![].into(),
            ..Default::default()
        };
        assert!(matches!(
            webp.to_grey(&DecodeLimits::default()),
            Err(ImageError::UnsupportedFormat(_))
        ));
        // A PNG header claiming 100000 x 100000 pixels.
        let mut png = c8.data.to_vec();
        png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let huge = CompressedImage {
            format: "png".into(),
            data: png.into(),
            ..Default::default()
        };
        assert!(huge.to_grey(&DecodeLimits::default()).is_err());
        // Empty format: sniffed.
        let sniffed = CompressedImage {
            format: String::new(),
            ..c8
        };
        assert_eq!(sniffed.to_grey(&DecodeLimits::default()).unwrap(), grey8);
    }
}
