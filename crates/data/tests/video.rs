//! Video decode by timestamp for every codec the linked FFmpeg can also encode here: H.264, HEVC
//! and AV1 (the codecs EgoDex and LeRobot datasets use). Frames carry flat colours that encode
//! their index, so a wrong frame (off by one) is detected, not just a wrong pixel. A file cut short,
//! with its index or mid-stream, is an error naming the file (and the frame), not fewer frames.

use bridgevla_data::image::RgbImage;
use bridgevla_data::video::{decode_at_times, encode_frames, encode_frames_with, has_encoder, probe};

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

/// Rewrites `src` with its index (`moov`) before the frame data, as `ffmpeg -movflags +faststart`
/// and streaming-friendly datasets do, so that a cut lands in the frame data, not the index.
fn faststart(src: &std::path::Path, dst: &std::path::Path) {
    use ffmpeg_next as ff;
    let mut ictx = ff::format::input(&src).unwrap();
    let mut octx = ff::format::output(&dst).unwrap();
    let ist = ictx.streams().best(ff::media::Type::Video).unwrap();
    let (index, itb) = (ist.index(), ist.time_base());
    let mut ost = octx.add_stream(ff::encoder::find(ff::codec::Id::None)).unwrap();
    ost.set_parameters(ist.parameters());
    unsafe { (*ost.parameters().as_mut_ptr()).codec_tag = 0 };
    let mut opts = ff::Dictionary::new();
    opts.set("movflags", "+faststart");
    octx.write_header_with(opts).unwrap();
    let otb = octx.stream(0).unwrap().time_base();
    for (s, mut p) in ictx.packets() {
        if s.index() == index {
            p.set_stream(0);
            p.rescale_ts(itb, otb);
            p.write_interleaved(&mut octx).unwrap();
        }
    }
    octx.write_trailer().unwrap();
}

/// Keeps the first `frac` of `src`'s bytes in `dst`.
fn cut(src: &std::path::Path, dst: &std::path::Path, frac: f64) {
    let bytes = std::fs::read(src).unwrap();
    std::fs::write(dst, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
}

fn thirty_frames(path: &std::path::Path) {
    let frames = (0..30).map(|i| Ok(RgbImage::new(64, 64, colour(i % 12).repeat(64 * 64)).unwrap()));
    encode_frames(path, frames, 10.0).unwrap();
}

#[test]
fn a_video_cut_with_its_index_is_an_error_that_says_so() {
    // The writer puts the index (`moov`) after the frame data, so a cut at 60 % loses it.
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.mp4");
    thirty_frames(&whole);
    let path = dir.path().join("cut-index.mp4");
    cut(&whole, &path, 0.6);
    for err in [
        probe(&path).unwrap_err().to_string(),
        decode_at_times(&path, &[0.0]).unwrap_err().to_string(),
    ] {
        assert!(
            err.contains("cut-index.mp4") && err.contains("truncated"),
            "{err}"
        );
    }
}

#[test]
fn a_video_cut_mid_stream_is_an_error_naming_the_file_and_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.mp4");
    thirty_frames(&whole);
    let front = dir.path().join("front.mp4");
    faststart(&whole, &front);
    assert_eq!(probe(&front).unwrap().frames, 30);
    let path = dir.path().join("cut-stream.mp4");
    cut(&front, &path, 0.6);
    // The frame count is not silently the frames that are left.
    let err = probe(&path).unwrap_err().to_string();
    assert!(
        err.contains("cut-stream.mp4") && err.contains("truncated") && err.contains("lists 30 frames"),
        "{err}"
    );
    // A frame past the cut is an error naming the file and the frame, not a shorter video.
    let err = decode_at_times(&path, &[0.0, 2.9]).unwrap_err().to_string();
    assert!(err.contains("cut-stream.mp4") && err.contains("frame "), "{err}");
    // Frames before the cut still decode to the right pictures.
    let imgs = decode_at_times(&path, &[0.0, 0.5]).unwrap();
    for (i, img) in [0usize, 5].into_iter().zip(&imgs) {
        let (got, want) = (img.pixel(30, 20), colour(i));
        assert!(
            (0..3).all(|c| (got[c] as i32 - want[c] as i32).abs() <= 8),
            "frame {i}: {got:?} vs {want:?}"
        );
    }
}
