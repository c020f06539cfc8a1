//! Video through the system FFmpeg (`ffmpeg-next`): decode frames of an mp4 segment by timestamp
//! (H.264, HEVC, AV1 — whatever the linked libavcodec decodes) into `RgbImage`s, count a file's
//! frames without decoding, and encode RGB frames to H.264 mp4 (libx264, else FFmpeg's native
//! MPEG-4 Part 2 encoder) for the v3.0 writer and the test fixtures.
//!
//! Frame selection follows LeRobot: the frame for timestamp `t` is the decoded frame whose
//! presentation time is nearest to `from_timestamp + t`, within half a frame interval.

use std::path::Path;
use std::sync::Once;

use ffmpeg_next as ff;

use crate::episode::{FrameSource, VideoSegment};
use crate::error::{DataError, Result};
use crate::image::RgbImage;

fn init() -> Result<()> {
    static INIT: Once = Once::new();
    let mut res = Ok(());
    INIT.call_once(|| {
        res = ff::init();
        // Quiet by default: a damaged file is reported through our own errors, with the path.
        ff::util::log::set_level(ff::util::log::Level::Fatal);
    });
    res.map_err(|e| DataError::Video {
        path: "<ffmpeg init>".into(),
        message: e.to_string(),
    })
}

fn verr(path: &Path, what: &str, e: impl std::fmt::Display) -> DataError {
    DataError::Video {
        path: path.into(),
        message: format!("{what}: {e}"),
    }
}

/// An error opening `path` (`what`: open, codec), with what the file's top-level mp4 boxes show (a
/// box cut short, no `moov` index) when FFmpeg's own message ("Invalid data found", "no video
/// stream") does not say that the file is truncated.
fn open_err(path: &Path, what: &str, e: impl std::fmt::Display) -> DataError {
    match mp4_damage(path) {
        Some(why) => verr(path, what, format!("{e} ({why})")),
        None => verr(path, what, e),
    }
}

/// Opens `path` for demuxing.
fn open_input(path: &Path) -> Result<ff::format::context::Input> {
    ff::format::input(&path).map_err(|e| open_err(path, "open", e))
}

/// What is wrong with an mp4's top-level box layout (`size: u32 BE, type: 4 bytes`, `size` 1 for a
/// 64-bit size after the type, 0 for "to the end of the file"), or `None` if it looks whole or is not
/// an mp4 at all.
fn mp4_damage(path: &Path) -> Option<String> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    let mut at = 0u64;
    let mut boxes = Vec::new();
    // Only the box headers are read: a video can be gigabytes.
    while at + 8 <= len {
        let mut head = [0u8; 16];
        f.seek(SeekFrom::Start(at)).ok()?;
        let n = (len - at).min(16) as usize;
        f.read_exact(&mut head[..n]).ok()?;
        let size32 = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as u64;
        let kind = String::from_utf8_lossy(&head[4..8]).into_owned();
        let size = match size32 {
            0 => len - at,
            1 if n == 16 => u64::from_be_bytes(head[8..16].try_into().ok()?),
            _ => size32,
        };
        if boxes.is_empty() && kind != "ftyp" {
            return None;
        }
        if size < 8 {
            return Some(format!("box `{kind}` at byte {at} has size {size}"));
        }
        if at + size > len {
            return Some(format!(
                "truncated: box `{kind}` at byte {at} needs {size} bytes, the file has {} from there",
                len - at
            ));
        }
        boxes.push(kind);
        at += size;
    }
    if boxes.is_empty() {
        return None;
    }
    if at < len {
        return Some(format!("truncated: {} stray bytes after the last box", len - at));
    }
    if !boxes.iter().any(|b| b == "moov") {
        return Some(format!("no `moov` index box (boxes: {})", boxes.join(", ")));
    }
    None
}

/// The next packet, `None` at the end of the file. Unlike `Input::packets`, which silently retries
/// past a read error (forever, on one that persists), an error is returned.
fn read_packet(ictx: &mut ff::format::context::Input, path: &Path) -> Result<Option<ff::Packet>> {
    let mut packet = ff::Packet::empty();
    match packet.read(ictx) {
        Ok(()) => Ok(Some(packet)),
        Err(ff::Error::Eof) => Ok(None),
        Err(e) => Err(verr(path, "read", e)),
    }
}

/// The error for a stream that ends before the frame count its index lists.
fn truncated(path: &Path, listed: i64, got: usize) -> DataError {
    verr(
        path,
        "truncated",
        format!("the index lists {listed} frames, the data ends after frame {got}"),
    )
}

/// Properties of a video's first video stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoInfo {
    pub width: u32,
    pub height: u32,
    /// Number of video packets (= frames for the streams we read and write).
    pub frames: usize,
    pub fps: f64,
}

/// Probes a file: size, frame rate, and its frame count by counting packets (no decoding). A file
/// whose data ends before the frame count its index lists (cut mid-stream) is an error.
pub fn probe(path: &Path) -> Result<VideoInfo> {
    init()?;
    let mut ictx = open_input(path)?;
    let stream = ictx
        .streams()
        .best(ff::media::Type::Video)
        .ok_or_else(|| open_err(path, "open", "no video stream"))?;
    let index = stream.index();
    let rate = stream.avg_frame_rate();
    let fps = if rate.denominator() != 0 {
        rate.numerator() as f64 / rate.denominator() as f64
    } else {
        0.0
    };
    let params = ff::codec::context::Context::from_parameters(stream.parameters())
        .map_err(|e| open_err(path, "codec", e))?;
    let dec = params.decoder().video().map_err(|e| open_err(path, "codec", e))?;
    let (width, height) = (dec.width(), dec.height());
    let listed = stream.frames();
    let mut frames = 0;
    while let Some(packet) = read_packet(&mut ictx, path)? {
        if packet.stream() == index {
            if packet.is_corrupt() {
                return Err(truncated(path, listed, frames));
            }
            frames += 1;
        }
    }
    if listed > frames as i64 {
        return Err(truncated(path, listed, frames));
    }
    Ok(VideoInfo {
        width,
        height,
        frames,
        fps,
    })
}

fn to_rgb(frame: &ff::util::frame::Video) -> RgbImage {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let stride = frame.stride(0);
    let src = frame.data(0);
    let mut data = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        data.extend_from_slice(&src[y * stride..y * stride + w * 3]);
    }
    RgbImage {
        width: w,
        height: h,
        data,
    }
}

/// Decodes the frames at `indices` of a segment (any order; each is decoded once).
pub fn decode_segment_frames(seg: &VideoSegment, indices: &[usize]) -> Result<Vec<RgbImage>> {
    let times: Vec<f64> = indices
        .iter()
        .map(|&i| {
            seg.timestamps
                .get(i)
                .map(|t| seg.from_timestamp + t)
                .ok_or_else(|| {
                    verr(
                        &seg.path,
                        "frame",
                        format!("frame {i} out of range ({} frames)", seg.timestamps.len()),
                    )
                })
        })
        .collect::<Result<_>>()?;
    decode_at_times(&seg.path, &times)
}

/// Decodes the frames nearest to each time (seconds from the file's start).
pub fn decode_at_times(path: &Path, times: &[f64]) -> Result<Vec<RgbImage>> {
    init()?;
    if times.is_empty() {
        return Ok(Vec::new());
    }
    let mut order: Vec<usize> = (0..times.len()).collect();
    order.sort_by(|&a, &b| times[a].total_cmp(&times[b]));
    let mut ictx = open_input(path)?;
    let stream = ictx
        .streams()
        .best(ff::media::Type::Video)
        .ok_or_else(|| open_err(path, "open", "no video stream"))?;
    let index = stream.index();
    let listed = stream.frames();
    let tb = stream.time_base();
    let tb = tb.numerator() as f64 / tb.denominator().max(1) as f64;
    let rate = stream.avg_frame_rate();
    let frame_dt = if rate.numerator() > 0 {
        rate.denominator() as f64 / rate.numerator() as f64
    } else {
        1.0 / 30.0
    };
    let ctx = ff::codec::context::Context::from_parameters(stream.parameters())
        .map_err(|e| open_err(path, "codec", e))?;
    let mut dec = ctx.decoder().video().map_err(|e| open_err(path, "codec", e))?;
    let first = times[order[0]];
    // Seek only when the first wanted frame is well into the file: seeking lands on the keyframe
    // at or before the target, and sequential decoding continues from there.
    if first > 1.0 {
        let ts = ((first - 0.5 * frame_dt).max(0.0) * 1e6) as i64;
        ictx.seek(ts, ..ts).map_err(|e| verr(path, "seek", e))?;
        dec.flush();
    }
    let mut scaler: Option<ff::software::scaling::Context> = None;
    let mut out: Vec<Option<RgbImage>> = vec![None; times.len()];
    let mut next = 0; // position in `order`
    let mut prev: Option<(f64, RgbImage)> = None;
    let mut decoded = ff::util::frame::Video::empty();
    // Assigns decoded frames to wanted times: a wanted time takes the frame nearest to it.
    let mut take = |t: f64, img: RgbImage, next: &mut usize, prev: &mut Option<(f64, RgbImage)>| {
        while *next < order.len() {
            let want = times[order[*next]];
            if t + 0.5 * frame_dt <= want {
                break; // this frame is before the wanted time; a later one is nearer
            }
            let pick = match prev {
                Some((pt, pimg)) if (want - *pt).abs() < (t - want).abs() => pimg.clone(),
                _ => img.clone(),
            };
            out[order[*next]] = Some(pick);
            *next += 1;
        }
        *prev = Some((t, img));
    };
    let mut receive =
        |dec: &mut ff::decoder::Video, next: &mut usize, prev: &mut Option<(f64, RgbImage)>| -> Result<()> {
            while dec.receive_frame(&mut decoded).is_ok() {
                let t = decoded.timestamp().or(decoded.pts()).unwrap_or(0) as f64 * tb;
                if scaler.is_none() {
                    scaler = Some(
                        ff::software::scaling::Context::get(
                            decoded.format(),
                            decoded.width(),
                            decoded.height(),
                            ff::format::Pixel::RGB24,
                            decoded.width(),
                            decoded.height(),
                            ff::software::scaling::Flags::BILINEAR,
                        )
                        .map_err(|e| verr(path, "scaler", e))?,
                    );
                }
                let mut rgb = ff::util::frame::Video::empty();
                scaler
                    .as_mut()
                    .expect("set above")
                    .run(&decoded, &mut rgb)
                    .map_err(|e| verr(path, "convert", e))?;
                take(t, to_rgb(&rgb), next, prev);
            }
            Ok(())
        };
    let mut packets = 0;
    // Where in the file a packet is, for errors: its time and the frame index that time gives.
    let at = |p: &ff::Packet| {
        let t = p.pts().or(p.dts()).unwrap_or(0) as f64 * tb;
        format!("frame {} (at {t:.3} s)", (t / frame_dt).round() as i64)
    };
    while next < order.len() {
        let Some(packet) = read_packet(&mut ictx, path)? else {
            break;
        };
        if packet.stream() != index {
            continue;
        }
        if packet.is_corrupt() {
            return Err(verr(
                path,
                "truncated",
                format!(
                    "{}: the packet is cut short (the index lists {listed} frames)",
                    at(&packet)
                ),
            ));
        }
        packets += 1;
        dec.send_packet(&packet)
            .map_err(|e| verr(path, "decode", format!("{}: {e}", at(&packet))))?;
        receive(&mut dec, &mut next, &mut prev)?;
    }
    if next < order.len() {
        dec.send_eof().map_err(|e| verr(path, "decode", e))?;
        receive(&mut dec, &mut next, &mut prev)?;
    }
    // Times past the last frame take the last frame when within half an interval of it.
    let last = prev;
    for (k, slot) in out.iter_mut().enumerate() {
        if slot.is_none() {
            match &last {
                Some((t, img)) if times[k] <= t + 0.5 * frame_dt + 1e-6 => *slot = Some(img.clone()),
                _ => {
                    // Read from the start, fewer packets than the index lists means the data was cut.
                    if first <= 1.0 && listed > packets as i64 {
                        return Err(truncated(path, listed, packets));
                    }
                    return Err(verr(
                        path,
                        "frame",
                        format!(
                            "no frame at {:.4} s (the video ends at {:.4} s)",
                            times[k],
                            last.as_ref().map_or(0.0, |l| l.0)
                        ),
                    ));
                }
            }
        }
    }
    Ok(out.into_iter().map(|o| o.expect("filled above")).collect())
}

/// Encodes all frames of `src` to an mp4 at `fps`: H.264 (libx264, `ultrafast`, CRF 18) when the
/// linked FFmpeg has it, else MPEG-4 Part 2. Width and height must be even (yuv420p).
pub fn encode_mp4(path: &Path, src: &FrameSource, fps: f64) -> Result<()> {
    let n = src.len();
    let frames = (0..n).map(|i| src.frame(i));
    encode_frames(path, frames, fps)
}

/// Encodes a stream of frames (all the same size) to an mp4; see [`encode_mp4`].
pub fn encode_frames(path: &Path, frames: impl Iterator<Item = Result<RgbImage>>, fps: f64) -> Result<()> {
    encode_frames_with(path, frames, fps, None)
}

/// Whether the linked FFmpeg has the named encoder (e.g. `libx265`, `libsvtav1`, `libaom-av1`).
pub fn has_encoder(name: &str) -> bool {
    init().is_ok() && ff::encoder::find_by_name(name).is_some()
}

/// [`encode_frames`] with a named FFmpeg encoder (`None`: libx264, else H.264, else MPEG-4).
pub fn encode_frames_with(
    path: &Path,
    frames: impl Iterator<Item = Result<RgbImage>>,
    fps: f64,
    encoder: Option<&str>,
) -> Result<()> {
    init()?;
    let mut frames = frames.peekable();
    let (w, h) = match frames.peek() {
        Some(Ok(f)) => (f.width as u32, f.height as u32),
        Some(Err(_)) => return Err(frames.next().expect("peeked").expect_err("peeked an error")),
        None => return Err(verr(path, "encode", "no frames")),
    };
    if w % 2 == 1 || h % 2 == 1 {
        return Err(verr(
            path,
            "encode",
            format!("{w}×{h}: width and height must be even for yuv420p"),
        ));
    }
    let mut octx = ff::format::output(&path).map_err(|e| verr(path, "create", e))?;
    let named = match encoder {
        Some(name) => Some(
            ff::encoder::find_by_name(name)
                .ok_or_else(|| verr(path, "encode", format!("FFmpeg has no encoder {name:?}")))?,
        ),
        None => None,
    };
    let codec = named
        .or_else(|| ff::encoder::find_by_name("libx264"))
        .or_else(|| ff::encoder::find(ff::codec::Id::H264))
        .or_else(|| ff::encoder::find(ff::codec::Id::MPEG4))
        .ok_or_else(|| verr(path, "encode", "FFmpeg has no H.264 or MPEG-4 encoder"))?;
    let global_header = octx.format().flags().contains(ff::format::Flags::GLOBAL_HEADER);
    let mut ost = octx.add_stream(codec).map_err(|e| verr(path, "stream", e))?;
    let milli = (fps * 1000.0).round() as i32;
    let time_base = ff::Rational::new(1000, milli);
    let mut enc = ff::codec::context::Context::new_with_codec(codec)
        .encoder()
        .video()
        .map_err(|e| verr(path, "encoder", e))?;
    enc.set_width(w);
    enc.set_height(h);
    enc.set_format(ff::format::Pixel::YUV420P);
    enc.set_time_base(time_base);
    enc.set_frame_rate(Some(ff::Rational::new(milli, 1000)));
    enc.set_gop(30);
    if global_header {
        enc.set_flags(ff::codec::Flags::GLOBAL_HEADER);
    }
    let mut opts = ff::Dictionary::new();
    match codec.name() {
        "libx264" | "libx265" => {
            opts.set("preset", "ultrafast");
            opts.set("crf", "18");
        }
        "libaom-av1" => {
            opts.set("cpu-used", "8");
            opts.set("crf", "20");
        }
        "libsvtav1" => {
            opts.set("preset", "12");
            opts.set("crf", "20");
        }
        _ => enc.set_bit_rate(4_000_000),
    }
    let mut encoder = enc.open_with(opts).map_err(|e| verr(path, "open encoder", e))?;
    ost.set_parameters(&encoder);
    ost.set_time_base(time_base);
    ost.set_avg_frame_rate(ff::Rational::new(milli, 1000));
    octx.write_header().map_err(|e| verr(path, "header", e))?;
    let ost_tb = octx.stream(0).map(|s| s.time_base()).unwrap_or(time_base);
    let mut scaler = ff::software::scaling::Context::get(
        ff::format::Pixel::RGB24,
        w,
        h,
        ff::format::Pixel::YUV420P,
        w,
        h,
        ff::software::scaling::Flags::BILINEAR,
    )
    .map_err(|e| verr(path, "scaler", e))?;
    let drain = |encoder: &mut ff::encoder::Video, octx: &mut ff::format::context::Output| -> Result<()> {
        let mut pkt = ff::Packet::empty();
        while encoder.receive_packet(&mut pkt).is_ok() {
            pkt.set_stream(0);
            pkt.rescale_ts(time_base, ost_tb);
            pkt.write_interleaved(octx).map_err(|e| verr(path, "write", e))?;
        }
        Ok(())
    };
    for (i, img) in frames.enumerate() {
        let img = img?;
        if (img.width as u32, img.height as u32) != (w, h) {
            return Err(verr(
                path,
                "encode",
                format!("frame {i} is {}×{}, frame 0 is {w}×{h}", img.width, img.height),
            ));
        }
        let mut rgb = ff::util::frame::Video::new(ff::format::Pixel::RGB24, w, h);
        let stride = rgb.stride(0);
        let dst = rgb.data_mut(0);
        for y in 0..h as usize {
            dst[y * stride..y * stride + w as usize * 3]
                .copy_from_slice(&img.data[y * w as usize * 3..(y + 1) * w as usize * 3]);
        }
        let mut yuv = ff::util::frame::Video::empty();
        scaler.run(&rgb, &mut yuv).map_err(|e| verr(path, "convert", e))?;
        yuv.set_pts(Some(i as i64));
        encoder.send_frame(&yuv).map_err(|e| verr(path, "encode", e))?;
        drain(&mut encoder, &mut octx)?;
    }
    encoder.send_eof().map_err(|e| verr(path, "encode", e))?;
    drain(&mut encoder, &mut octx)?;
    octx.write_trailer().map_err(|e| verr(path, "trailer", e))?;
    Ok(())
}
