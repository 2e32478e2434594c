//! The agent's Zenoh camera source against a real Zenoh peer on loopback
//! (a free TCP port, no scouting): frames published as the SITL publishes
//! them, bytes with a `FrameMeta` attachment, come out of `ZenohSource` as
//! images with their own time_s and seq, for Gray8, Rgb8 and JPEG; a frame
//! whose bytes do not fit its metadata, a JPEG whose size contradicts it and
//! a sample without attachment are each reported as `SourceError::BadFrame`
//! with the reason, and the source goes on with the next frame.

use std::io::Cursor;
use std::time::{Duration, Instant};

use image::{DynamicImage, GrayImage, ImageFormat, RgbImage};
use rowpilot_agent::source::{Frame, FrameSource, SourceError, ZenohSource};
use rowpilot_bus::zenoh::Wait;
use rowpilot_bus::{self as bus, BusConfig};
use rowpilot_core::protocol::{FrameMeta, Payload, PixelFormat, Topic, VehicleId};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn meta(seq: u64, width: u32, height: u32, format: PixelFormat) -> FrameMeta {
    FrameMeta {
        v: FrameMeta::VERSION,
        time_s: 100.0 + seq as f64 * 0.1,
        seq,
        width,
        height,
        format,
    }
}

fn gray(w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| image::Luma([(x * 7 + y * 3) as u8]))
}

/// The next result of the source within 5 s.
fn next(src: &mut ZenohSource) -> Result<Frame, SourceError> {
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        assert!(Instant::now() < end, "nothing from the source in 5 s");
        if let Some(f) = src.next_frame(Duration::from_millis(100)).transpose() {
            return f;
        }
    }
}

#[test]
fn frames_arrive_with_their_stamps_and_bad_ones_are_named() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let camera = bus::open(&BusConfig::peer(&[&ep], &[])).unwrap();
    let agent = bus::open(&BusConfig::peer(&[], &[&ep])).unwrap();
    let id = VehicleId::new("cam1").unwrap();
    let key = id.key(Topic::Camera);
    let mut src = ZenohSource::new(&agent, &id).unwrap();
    assert!(src.vehicle_time());
    let publisher = bus::frame_publisher(&camera, &key).unwrap();

    // Gray8. The subscription reaches the publisher asynchronously: repeat
    // the first frame until it arrives.
    let g = gray(8, 4);
    let m1 = meta(1, 8, 4, PixelFormat::Gray8);
    let end = Instant::now() + Duration::from_secs(10);
    let f = loop {
        assert!(Instant::now() < end, "no frame crossed in 10 s");
        bus::put_frame(&publisher, &m1, g.as_raw().clone()).unwrap();
        if let Some(f) = src.next_frame(Duration::from_millis(100)).unwrap() {
            break f;
        }
    };
    assert_eq!((f.seq, f.time_s), (1, m1.time_s));
    assert_eq!(f.image.as_luma8().expect("grey"), &g);
    // The repeats of the warm-up may follow; drain them.
    while let Ok(Some(_)) = src.next_frame(Duration::from_millis(300)) {}

    // Rgb8.
    let rgb = RgbImage::from_fn(6, 5, |x, y| image::Rgb([x as u8 * 40, y as u8 * 50, 200]));
    let m2 = meta(2, 6, 5, PixelFormat::Rgb8);
    bus::put_frame(&publisher, &m2, rgb.as_raw().clone()).unwrap();
    let f = next(&mut src).unwrap();
    assert_eq!((f.seq, f.time_s), (2, m2.time_s));
    assert_eq!(f.image.as_rgb8().expect("rgb"), &rgb);

    // Bytes that do not fit: 8x4 grey needs 32 bytes.
    let m3 = meta(3, 8, 4, PixelFormat::Gray8);
    bus::put_frame(&publisher, &m3, vec![0u8; 31]).unwrap();
    match next(&mut src) {
        Err(SourceError::BadFrame { seq, what }) => {
            assert_eq!(seq, 3);
            assert!(what.contains("needs 32 bytes, got 31"), "{what}");
            assert!(what.contains("rowpilot/cam1/camera"), "{what}");
        }
        other => panic!("a short frame gave {other:?}"),
    }

    // A JPEG: decoded, its size checked against the metadata.
    let mut jpeg = Vec::new();
    DynamicImage::ImageLuma8(gray(16, 8))
        .write_to(&mut Cursor::new(&mut jpeg), ImageFormat::Jpeg)
        .unwrap();
    let m4 = meta(4, 16, 8, PixelFormat::Jpeg);
    bus::put_frame(&publisher, &m4, jpeg.clone()).unwrap();
    let f = next(&mut src).unwrap();
    assert_eq!((f.seq, f.time_s), (4, m4.time_s));
    assert_eq!((f.image.width(), f.image.height()), (16, 8));
    let m5 = meta(5, 32, 8, PixelFormat::Jpeg);
    bus::put_frame(&publisher, &m5, jpeg).unwrap();
    match next(&mut src) {
        Err(SourceError::BadFrame { seq: 5, what }) => {
            assert!(what.contains("JPEG size"), "{what}")
        }
        other => panic!("a mislabelled JPEG gave {other:?}"),
    }

    // No attachment at all.
    camera.put(&key, vec![1u8; 32]).wait().unwrap();
    match next(&mut src) {
        Err(SourceError::BadFrame { what, .. }) => {
            assert!(what.contains("no attachment"), "{what}")
        }
        other => panic!("a frame without metadata gave {other:?}"),
    }

    // The source goes on; the bad frames were reported, not dropped.
    let m6 = meta(6, 8, 4, PixelFormat::Gray8);
    bus::put_frame(&publisher, &m6, g.as_raw().clone()).unwrap();
    let f = next(&mut src).unwrap();
    assert_eq!((f.seq, f.time_s), (6, m6.time_s));
    assert_eq!(src.dropped(), 0, "bad frames counted as dropped");
    // A gap in the sequence is counted as dropped.
    bus::put_frame(
        &publisher,
        &meta(9, 8, 4, PixelFormat::Gray8),
        g.as_raw().clone(),
    )
    .unwrap();
    assert_eq!(next(&mut src).unwrap().seq, 9);
    assert_eq!(src.dropped(), 2);
}
