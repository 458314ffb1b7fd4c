//! Reading MCAP files written by other tools (tests/data/ros2-mcap).

use std::path::PathBuf;

use gyrocal_mcap::{
    Access, DecodeError, DecodeLimits, Decoded, ImageError, MessageFilter, MessageType, Recording,
    RecordingError, decode, decode_grey,
};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/ros2-mcap")
        .join(name)
}

const FILES: [&str; 3] = [
    "rosbags_test_bag.mcap",
    "rosbag2_talker_zstd.mcap",
    "rosbag2_cdr_test.mcap",
];

#[test]
fn every_reference_file_opens_and_summarises() {
    for name in FILES {
        let rec = Recording::open(data(name)).unwrap();
        assert_eq!(rec.profile(), "ros2", "{name}");
        let s = rec.summary().unwrap();
        assert!(s.message_count > 0, "{name}");
        assert!(!s.topics.is_empty(), "{name}");
        // Every message the iterator yields is counted in the summary, and vice versa.
        let n = rec
            .messages(&MessageFilter::all())
            .unwrap()
            .collect::<Result<Vec<_>, _>>()
            .unwrap()
            .len() as u64;
        assert_eq!(n, s.message_count, "{name}");
        for t in &s.topics {
            if t.message_count > 0 {
                assert!(t.first_log_time <= t.last_log_time, "{name} {}", t.topic);
            }
        }
        println!(
            "{name}: {:?}, {} topics, {} messages",
            rec.access(),
            s.topics.len(),
            s.message_count
        );
    }
}

#[test]
fn rosbags_file_without_statistics() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    let s = rec.summary().unwrap();
    assert!(!s.has_statistics);
    assert_eq!(s.topics.len(), 94);
    assert!(
        s.topics.iter().all(|t| t.message_count == 2),
        "2 messages per topic"
    );
    assert_eq!(
        s.compression.get("").map(|c| c.chunks),
        Some(1),
        "{:?}",
        s.compression
    );
    let imu = s.topic("/test/sensor_msgs/imu").unwrap();
    assert_eq!(imu.schema_name, "sensor_msgs/msg/Imu");
    assert_eq!(imu.schema_encoding, "ros2msg");
    assert_eq!(imu.message_encoding, "cdr");
    assert_eq!(
        imu.decodable.map(|d| d.message_type),
        Some(MessageType::Imu)
    );
    // Unknown schemas are listed, not decoded.
    let js = s.topic("/test/sensor_msgs/joint_state").unwrap();
    assert!(js.decodable.is_none());
    assert!(
        js.not_decodable
            .as_deref()
            .unwrap()
            .contains("sensor_msgs/msg/JointState")
    );
}

#[test]
fn talker_zstd() {
    let rec = Recording::open(data("rosbag2_talker_zstd.mcap")).unwrap();
    let s = rec.summary().unwrap();
    assert!(s.compression.contains_key("zstd"), "{:?}", s.compression);
    assert!(
        s.topics
            .iter()
            .any(|t| t.schema_name == "std_msgs/msg/String")
    );
    // Not an image topic: decoding is a typed schema error naming the topic.
    let topic = &s
        .topics
        .iter()
        .find(|t| t.schema_name == "std_msgs/msg/String")
        .unwrap()
        .topic;
    let msg = rec
        .messages(&MessageFilter::all().topic(topic.as_str()))
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let e = decode(&msg).unwrap_err();
    assert!(matches!(e, RecordingError::Schema { .. }), "{e}");
    assert!(e.to_string().contains(topic.as_str()), "{e}");
}

#[test]
fn libmcap_file() {
    let rec = Recording::open(data("rosbag2_cdr_test.mcap")).unwrap();
    assert!(rec.library().contains("libmcap"), "{}", rec.library());
    let s = rec.summary().unwrap();
    assert!(
        s.topics
            .iter()
            .any(|t| t.schema_name == "test_msgs/msg/BasicTypes")
    );
}

fn first(rec: &Recording, topic: &str) -> gyrocal_mcap::RawMessage {
    rec.messages(&MessageFilter::all().topic(topic))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
}

#[test]
fn imu_decodes() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    let msgs: Vec<_> = rec
        .messages(&MessageFilter::all().topic("/test/sensor_msgs/imu"))
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(msgs.len(), 2);
    for (i, m) in msgs.iter().enumerate() {
        assert_eq!(m.index, i as u64);
        let Decoded::Imu(imu) = decode(m).unwrap() else {
            panic!("not an Imu")
        };
        let w = imu.angular_velocity;
        assert_eq!((w.x, w.y, w.z), (0.01, 0.02, 0.03));
        let a = imu.linear_acceleration;
        assert_eq!((a.x, a.y, a.z), (0.1, 0.2, 9.8));
        let q = imu.orientation;
        assert_eq!((q.x, q.y, q.z, q.w), (0.0, 0.0, 0.0, 1.0));
    }
}

#[test]
fn inconsistent_image_is_rejected_naming_topic_and_message() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    let m = first(&rec, "/test/sensor_msgs/image");
    let e = decode(&m).unwrap_err();
    let RecordingError::Message {
        topic,
        index,
        log_time,
        source,
        ..
    } = &e
    else {
        panic!("{e}")
    };
    assert_eq!(topic, "/test/sensor_msgs/image");
    assert_eq!((*index, *log_time), (0, m.log_time));
    assert!(
        matches!(
            source,
            DecodeError::Image(ImageError::DataTooShort {
                len: 30,
                needed: 921_600,
                ..
            })
        ),
        "{source}"
    );
    let text = e.to_string();
    assert!(
        text.contains("/test/sensor_msgs/image") && text.contains("message 0"),
        "{text}"
    );
    assert!(text.contains("rosbags_test_bag.mcap"), "{text}");
    assert!(decode_grey(&m, &DecodeLimits::default()).is_err());
}

#[test]
fn undecodable_compressed_image_is_an_error_naming_topic_and_message() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    let m = first(&rec, "/test/sensor_msgs/compressed_image");
    let Decoded::CompressedImage(c) = decode(&m).unwrap() else {
        panic!()
    };
    assert_eq!(c.format, "jpeg");
    assert_eq!(c.data.len(), 10);
    let e = decode_grey(&m, &DecodeLimits::default()).unwrap_err();
    let RecordingError::Message {
        topic,
        index,
        source,
        ..
    } = &e
    else {
        panic!("{e}")
    };
    assert_eq!(
        (topic.as_str(), *index),
        ("/test/sensor_msgs/compressed_image", 0)
    );
    assert!(
        matches!(source, DecodeError::Image(ImageError::NotDecodable { .. })),
        "{source}"
    );
}

#[test]
fn camera_info_decodes() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    let m = first(&rec, "/test/sensor_msgs/camera_info");
    let Decoded::CameraInfo(ci) = decode(&m).unwrap() else {
        panic!()
    };
    assert_eq!(ci.distortion_model, "plumb_bob");
    assert_eq!(
        (ci.k[0], ci.k[4], ci.k[2], ci.k[5], ci.k[8]),
        (525.0, 525.0, 320.0, 240.0, 1.0)
    );
    println!("{ci:?}");
}

#[test]
fn topic_and_time_filters_on_a_foreign_file() {
    let rec = Recording::open(data("rosbags_test_bag.mcap")).unwrap();
    assert_eq!(rec.access(), &Access::Indexed);
    let s = rec.summary().unwrap();
    let imu = s.topic("/test/sensor_msgs/imu").unwrap();
    let (t0, t1) = (imu.first_log_time.unwrap(), imu.last_log_time.unwrap());
    let only_first: Vec<_> = rec
        .messages(&MessageFilter::all().topic("/test/sensor_msgs/imu").end(t0))
        .unwrap()
        .map(|m| m.unwrap().log_time)
        .collect();
    assert_eq!(only_first, vec![t0]);
    let e = rec
        .messages(&MessageFilter::all().topic("/no/such/topic"))
        .unwrap_err();
    assert!(matches!(e, RecordingError::UnknownTopic { .. }), "{e}");
    let e = rec
        .messages(&MessageFilter::all().start(t1).end(t0))
        .unwrap_err();
    assert!(t1 == t0 || matches!(e, RecordingError::BadTimeRange { .. }));
}
