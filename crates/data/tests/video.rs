//! Video decode by timestamp for every codec the linked FFmpeg can also encode here: H.264, HEVC
//! and AV1 (the codecs EgoDex and LeRobot datasets use). Frames carry flat colours that encode
//! their index, so a wrong frame (off by one) is detected, not just a wrong pixel.

use bridgevla_data::image::RgbImage;
use bridgevla_data::video::{decode_at_times, encode_frames_with, has_encoder, probe};

fn colour(i: usize) -> [u8; 3] {
    [(i * 20 + 10) as u8, 128, (250 - i * 20) as u8]
}

fn round_trip(encoder: &str) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(format!("{encoder}.mp4"));
    let frames = (0..12).map(|i| Ok(RgbImage::new(64, 64, colour(i).repeat(64 * 64)).unwrap()));
    encode_frames_with(&path, frames, 10.0, Some(encoder)).unwrap();
    let info = probe(&path).unwrap();
    assert_eq!((info.width, info.height, info.frames), (64, 64, 12), "{encoder}");
    let picks = [0.0, 0.5, 0.3, 1.1];
    let imgs = decode_at_times(&path, &picks).unwrap();
    for (t, img) in picks.iter().zip(&imgs) {
        let want = colour((t * 10.0f64).round() as usize);
        let got = img.pixel(30, 20);
        for c in 0..3 {
            assert!(
                (got[c] as i32 - want[c] as i32).abs() <= 8,
                "{encoder} t={t}: {got:?} vs {want:?}"
            );
        }
    }
    // Past the end (more than half a frame after the last) is an error naming the file.
    let err = decode_at_times(&path, &[1.5]).unwrap_err().to_string();
    assert!(err.contains(&format!("{encoder}.mp4")), "{err}");
}

#[test]
fn h264() {
    round_trip("libx264");
}

#[test]
fn hevc_and_av1_where_an_encoder_is_linked() {
    let mut tried = Vec::new();
    for enc in ["libx265", "libsvtav1", "libaom-av1"] {
        if has_encoder(enc) {
            round_trip(enc);
            tried.push(enc);
        }
    }
    // Debian's FFmpeg links x265 and an AV1 encoder; a build without both should be noticed.
    assert!(
        tried.contains(&"libx265") && tried.len() >= 2,
        "encoders found: {tried:?}"
    );
}
