//! Pixel formats a UVC camera sends, to RGB8: YUYV (4:2:2, BT.601 limited range) by an integer loop, MJPEG by zune-jpeg.
//!
//! YUYV: UVC cameras send studio-swing BT.601 (Y 16–235, Cb/Cr 16–240 around 128), so the conversion
//! is the fixed-point form of `R = 1.164 (Y−16) + 1.596 (Cr−128)` and friends with 8 fractional
//! bits, rounded, clamped. Rows may be padded: V4L2's `bytesperline` is the stride, not `2 × width`.
//!
//! MJPEG: many UVC cameras leave the Huffman tables out of every frame (Motion-JPEG as in AVI:
//! the tables are the standard ones of JPEG Annex K.3, and the frame says so by an `AVI1` APP0
//! segment, or not at all). zune-jpeg fills the standard tables only when it sees that `AVI1`
//! segment, so a frame with no DHT and no `AVI1` is decoded from a copy with that segment inserted
//! after SOI. That copy allocates; decoding is never on a capture thread (see the parent module),
//! and zune-jpeg allocates its own working buffers per decode anyway.

use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// YUYV to RGB8 for one frame. `src` holds `height_px` rows `stride_bytes` apart, each starting with
/// `width_px × 2` bytes Y0 U Y1 V …; `dst` is exactly `width_px × height_px × 3` bytes.
pub fn yuyv_to_rgb8(
    src: &[u8],
    width_px: u32,
    height_px: u32,
    stride_bytes: usize,
    dst: &mut [u8],
) -> Result<(), String> {
    let (w, h) = (width_px as usize, height_px as usize);
    if w % 2 != 0 {
        return Err(format!("YUYV needs an even width, got {w} px"));
    }
    let row_bytes = w * 2;
    if stride_bytes < row_bytes {
        return Err(format!("YUYV stride {stride_bytes} B is shorter than a row of {w} px ({row_bytes} B)"));
    }
    let needed = if h == 0 { 0 } else { stride_bytes * (h - 1) + row_bytes };
    if src.len() < needed {
        return Err(format!(
            "YUYV frame of {} B is short: {w}×{h} px with stride {stride_bytes} B needs {needed} B",
            src.len()
        ));
    }
    if dst.len() != w * h * 3 {
        return Err(format!("RGB buffer of {} B for {w}×{h} px (needs {} B)", dst.len(), w * h * 3));
    }
    for (row_in, row_out) in src.chunks(stride_bytes).take(h).zip(dst.chunks_exact_mut(w * 3)) {
        for (yuyv, rgb) in row_in[..row_bytes].chunks_exact(4).zip(row_out.chunks_exact_mut(6)) {
            let (d, e) = (i32::from(yuyv[1]) - 128, i32::from(yuyv[3]) - 128);
            for (k, y) in [yuyv[0], yuyv[2]].into_iter().enumerate() {
                let c = 298 * (i32::from(y) - 16);
                rgb[3 * k] = clamp_u8((c + 409 * e + 128) >> 8);
                rgb[3 * k + 1] = clamp_u8((c - 100 * d - 208 * e + 128) >> 8);
                rgb[3 * k + 2] = clamp_u8((c + 516 * d + 128) >> 8);
            }
        }
    }
    Ok(())
}

#[inline]
fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// The APP0 segment that tells zune-jpeg "Motion-JPEG: use the standard Huffman tables".
const AVI1_APP0: [u8; 9] = [0xFF, 0xE0, 0x00, 0x07, b'A', b'V', b'I', b'1', 0x00];

/// Decodes one JPEG into `out` (RGB8, exactly `width_px × height_px × 3` bytes). The JPEG must be that size:
/// a camera that changed its size behind the driver's back would otherwise shift every pixel the policy sees.
pub fn decode_jpeg_rgb8(jpeg: &[u8], width_px: u32, height_px: u32, out: &mut [u8]) -> Result<(), String> {
    let expected = width_px as usize * height_px as usize * 3;
    if out.len() != expected {
        return Err(format!("RGB buffer of {} B for {width_px}×{height_px} px (needs {expected} B)", out.len()));
    }
    match scan_jpeg_headers(jpeg)? {
        JpegTables { has_dht: false, has_avi1: false } => {
            let mut patched = Vec::with_capacity(jpeg.len() + AVI1_APP0.len());
            patched.extend_from_slice(&jpeg[..2]);
            patched.extend_from_slice(&AVI1_APP0);
            patched.extend_from_slice(&jpeg[2..]);
            decode_checked(&patched, width_px, height_px, out)
        }
        _ => decode_checked(jpeg, width_px, height_px, out),
    }
}

fn decode_checked(jpeg: &[u8], width_px: u32, height_px: u32, out: &mut [u8]) -> Result<(), String> {
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        // Refuse to even allocate for a frame bigger than the stated one.
        .set_max_width(width_px as usize)
        .set_max_height(height_px as usize);
    let mut decoder = JpegDecoder::new_with_options(ZCursor::new(jpeg), options);
    decoder.decode_headers().map_err(|e| format!("MJPEG frame does not decode: {e:?}"))?;
    let got = decoder.dimensions().unwrap_or((0, 0));
    if got != (width_px as usize, height_px as usize) {
        return Err(format!("MJPEG frame is {}×{} px, the stream was set to {width_px}×{height_px}", got.0, got.1));
    }
    decoder.decode_into(out).map_err(|e| format!("MJPEG frame does not decode: {e:?}"))
}

/// Which tables a JPEG carries before its first scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct JpegTables {
    has_dht: bool,
    has_avi1: bool,
}

/// Walks the marker segments from SOI to the first SOS.
fn scan_jpeg_headers(jpeg: &[u8]) -> Result<JpegTables, String> {
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
        return Err(format!("MJPEG frame of {} B does not start with a JPEG SOI marker", jpeg.len()));
    }
    let mut tables = JpegTables { has_dht: false, has_avi1: false };
    let mut i = 2;
    loop {
        // Markers may be preceded by any number of 0xFF fill bytes.
        while jpeg.get(i) == Some(&0xFF) && jpeg.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        let (Some(&0xFF), Some(&marker)) = (jpeg.get(i), jpeg.get(i + 1)) else {
            return Err(format!("MJPEG frame is truncated or corrupt at byte {i} (no scan found)"));
        };
        i += 2;
        match marker {
            0xDA => return Ok(tables),      // SOS: the entropy-coded data starts here.
            0x01 | 0xD0..=0xD7 => continue, // TEM, RSTn: no length.
            _ => {}
        }
        let len = match (jpeg.get(i), jpeg.get(i + 1)) {
            (Some(&hi), Some(&lo)) => usize::from(u16::from_be_bytes([hi, lo])),
            _ => return Err(format!("MJPEG frame is truncated at byte {i}")),
        };
        if len < 2 || i + len > jpeg.len() {
            return Err(format!("MJPEG frame has a bad segment length {len} at byte {i}"));
        }
        if marker == 0xC4 {
            tables.has_dht = true;
        }
        if marker == 0xE0 && jpeg[i + 2..i + len].starts_with(b"AVI1") {
            tables.has_avi1 = true;
        }
        i += len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode_jpeg(rgb: &[u8], width_px: u16, height_px: u16) -> Vec<u8> {
        let mut out = Vec::new();
        let encoder = jpeg_encoder::Encoder::new(&mut out, 95);
        encoder.encode(rgb, width_px, height_px, jpeg_encoder::ColorType::Rgb).unwrap();
        out
    }

    /// A 32×16 test card: left half red, right half blue, a green bottom band.
    fn test_card() -> Vec<u8> {
        let mut rgb = Vec::new();
        for v in 0..16 {
            for u in 0..32 {
                rgb.extend_from_slice(match (u < 16, v >= 12) {
                    (_, true) => &[0, 200, 0],
                    (true, false) => &[220, 20, 20],
                    (false, false) => &[20, 20, 220],
                });
            }
        }
        rgb
    }

    /// The JPEG without its DHT segments, as many UVC cameras send it.
    fn strip_dht(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut i = 2;
        loop {
            let marker = jpeg[i + 1];
            if marker == 0xDA {
                out.extend_from_slice(&jpeg[i..]);
                return out;
            }
            let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
            if marker != 0xC4 {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
    }

    fn close(a: &[u8], b: &[u8], tol: u8) -> bool {
        a.iter().zip(b).all(|(x, y)| x.abs_diff(*y) <= tol)
    }

    #[test]
    fn yuyv_converts_bt601_limited_range_and_skips_row_padding() {
        // Two rows of 4 px, stride 12 B (4 B padding): black, white, then pure-ish red and blue pairs.
        #[rustfmt::skip]
        let src = [
            16, 128, 235, 128,   16, 128, 235, 128,   0xAA, 0xAA, 0xAA, 0xAA,
            81, 90, 81, 240,     41, 240, 41, 110,    0xAA, 0xAA, 0xAA, 0xAA,
        ];
        let mut dst = [0u8; 4 * 2 * 3];
        yuyv_to_rgb8(&src, 4, 2, 12, &mut dst).unwrap();
        assert_eq!(&dst[..12], &[0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255]);
        // BT.601 red is Y 81, Cb 90, Cr 240; blue is Y 41, Cb 240, Cr 110.
        assert!(close(&dst[12..18], &[255, 0, 0, 255, 0, 0], 2), "{:?}", &dst[12..18]);
        assert!(close(&dst[18..24], &[0, 0, 255, 0, 0, 255], 2), "{:?}", &dst[18..24]);
        // The last row need not carry its padding.
        let mut dst = [0u8; 4 * 2 * 3];
        assert!(yuyv_to_rgb8(&src[..20], 4, 2, 12, &mut dst).is_ok());
    }

    #[test]
    fn yuyv_refuses_bad_geometry() {
        let mut dst = vec![0u8; 3 * 2 * 3];
        assert!(yuyv_to_rgb8(&[0; 12], 3, 2, 6, &mut dst).unwrap_err().contains("even width"));
        let mut dst = vec![0u8; 4 * 2 * 3];
        assert!(yuyv_to_rgb8(&[0; 16], 4, 2, 6, &mut dst).unwrap_err().contains("stride"));
        assert!(yuyv_to_rgb8(&[0; 15], 4, 2, 8, &mut dst).unwrap_err().contains("short"));
        assert!(yuyv_to_rgb8(&[0; 16], 4, 2, 8, &mut dst[..5]).unwrap_err().contains("RGB buffer"));
    }

    #[test]
    fn jpeg_decodes_to_the_encoded_picture() {
        let card = test_card();
        let jpeg = encode_jpeg(&card, 32, 16);
        let mut out = vec![0u8; card.len()];
        decode_jpeg_rgb8(&jpeg, 32, 16, &mut out).unwrap();
        // JPEG is lossy (and chroma is subsampled): compare away from the colour edges.
        for (u, v, want) in [(3, 3, [220, 20, 20]), (28, 4, [20, 20, 220]), (8, 14, [0, 200, 0]), (24, 14, [0, 200, 0])]
        {
            let i = (v * 32 + u) * 3;
            assert!(close(&out[i..i + 3], &want, 12), "pixel ({u}, {v}) {:?}, want {want:?}", &out[i..i + 3]);
        }
    }

    #[test]
    fn jpeg_without_huffman_tables_decodes_like_uvc_mjpeg() {
        let card = test_card();
        let jpeg = encode_jpeg(&card, 32, 16);
        let bare = strip_dht(&jpeg);
        assert!(bare.len() < jpeg.len());
        assert_eq!(scan_jpeg_headers(&bare).unwrap(), JpegTables { has_dht: false, has_avi1: false });
        assert!(scan_jpeg_headers(&jpeg).unwrap().has_dht);
        // jpeg-encoder uses the standard tables, so the bare frame decodes to the same bytes.
        let (mut full, mut from_bare) = (vec![0u8; card.len()], vec![0u8; card.len()]);
        decode_jpeg_rgb8(&jpeg, 32, 16, &mut full).unwrap();
        decode_jpeg_rgb8(&bare, 32, 16, &mut from_bare).unwrap();
        assert_eq!(full, from_bare);
    }

    #[test]
    fn jpeg_of_another_size_or_garbage_is_refused() {
        let card = test_card();
        let jpeg = encode_jpeg(&card, 32, 16);
        let mut out = vec![0u8; 16 * 16 * 3];
        let e = decode_jpeg_rgb8(&jpeg, 16, 16, &mut out).unwrap_err();
        assert!(e.contains("does not decode") || e.contains("32×16"), "{e}");
        let mut out = vec![0u8; card.len()];
        assert!(decode_jpeg_rgb8(&[0, 1, 2, 3], 32, 16, &mut out).unwrap_err().contains("SOI"));
        assert!(decode_jpeg_rgb8(&jpeg[..40], 32, 16, &mut out).is_err(), "truncated headers");
        assert!(decode_jpeg_rgb8(&jpeg, 32, 16, &mut out[..10]).unwrap_err().contains("RGB buffer"));
    }
}
