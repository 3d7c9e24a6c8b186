//! A mot3d detector written from schemas/README.md alone (zenoh + rmpv, no mot3d code).
//!
//!     rust_detector --data ../shared/kitti --seqs 0000,0007 --name pointrcnn \
//!         --endpoint tcp/127.0.0.1:7447 --wait-for tracker,evaluator
//!
//! It "detects" by reading the AB3DMOT detection files DIR/detections/<detections>_<Category>/SSSS.txt
//! (schemas/README.md section 16) and publishes, per stream and frame, one mot3d.detections message
//! on mot/<stream>/detections/<name>, then the stream's end on mot/<stream>/eos/<name> (the ten
//! steps of section 1). The same command line as examples/python_detector.py.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rmpv::Value;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// The order `mot3d track` uses (section 16).
const CATEGORIES: [&str; 3] = ["Car", "Pedestrian", "Cyclist"];

type Error = Box<dyn std::error::Error + Send + Sync>;

struct Args {
    data: PathBuf,
    seqs: Option<Vec<String>>,
    name: String,
    detections: Option<String>,
    endpoint: String,
    wait_for: Vec<String>,
    wait_timeout: f64,
}

fn parse_args() -> Result<Args, Error> {
    let mut args = Args {
        data: PathBuf::new(),
        seqs: None,
        name: "pointrcnn".into(),
        detections: None,
        endpoint: "tcp/127.0.0.1:7447".into(),
        wait_for: vec!["tracker".into()],
        wait_timeout: 60.0,
    };
    let mut data = None;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let list = |v: String| v.split(',').filter(|s| !s.is_empty()).map(String::from).collect::<Vec<_>>();
        match flag.as_str() {
            "--data" => data = Some(PathBuf::from(value()?)),
            "--seqs" => args.seqs = Some(list(value()?)),
            "--name" => args.name = value()?,
            "--detections" => args.detections = Some(value()?),
            "--endpoint" => args.endpoint = value()?,
            "--wait-for" => args.wait_for = list(value()?),
            "--wait-timeout" => args.wait_timeout = value()?.parse()?,
            "-h" | "--help" => {
                println!("usage: rust_detector --data DIR [--seqs A,B] [--name S] [--detections D] [--endpoint E] [--wait-for tracker,...] [--wait-timeout S]");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    args.data = data.ok_or("--data is required")?;
    Ok(args)
}

// -- reading the KITTI files (section 16) -------------------------------------------------------

fn frame_counts(data: &Path) -> Result<BTreeMap<String, usize>, Error> {
    for path in [data.join("seqmap.txt"), data.join("reference").join("seqmap.train.txt")] {
        if !path.is_file() {
            continue;
        }
        let mut counts = BTreeMap::new();
        for (i, line) in std::fs::read_to_string(&path)?.lines().enumerate() {
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.is_empty() {
                continue;
            }
            let n = (fields.len() == 4).then(|| fields[3].parse::<usize>().ok()).flatten();
            let n = n.ok_or_else(|| format!("{}:{}: expected '<seq> empty 000000 <frames>'", path.display(), i + 1))?;
            counts.insert(fields[0].to_string(), n);
        }
        return Ok(counts);
    }
    Err(format!("{}: no seqmap.txt or reference/seqmap.train.txt (the frame count of each sequence)", data.display()).into())
}

/// The rows of a detection file (15 numbers each), in file order, parsed as float64.
fn read_rows(path: &Path) -> Result<Vec<[f64; 15]>, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let values: Vec<f64> = line.split(',').filter_map(|v| v.trim().parse::<f64>().ok()).collect();
        if values.len() != 15 || line.split(',').count() != 15 || !values.iter().all(|v| v.is_finite()) {
            return Err(format!("{}:{}: expected 15 numbers frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,ry,alpha", path.display(), i + 1).into());
        }
        rows.push(values.try_into().unwrap());
    }
    Ok(rows)
}

/// Section 7: ((a + pi) mod 2pi) - pi with the floor modulo: [-pi, pi).
fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

#[derive(Default)]
struct Frame {
    boxes: Vec<f64>, // N x 7, row-major
    scores: Vec<f64>,
    classes: Vec<String>,
    bbox2d: Vec<f64>, // N x 4
    alpha: Vec<f64>,
}

impl Frame {
    /// A KITTI row: camera box (h w l, bottom centre x y z, ry) -> ego box x y z l w h yaw.
    fn push(&mut self, class: &str, r: &[f64; 15]) {
        let (h, w, l, xc, yc, zc, ry) = (r[7], r[8], r[9], r[10], r[11], r[12], r[13]);
        self.boxes.extend_from_slice(&[zc, -xc, -yc + h / 2.0, l, w, h, wrap(-ry - PI / 2.0)]);
        self.scores.push(r[6]);
        self.classes.push(class.to_string());
        self.bbox2d.extend_from_slice(&r[2..6]);
        self.alpha.push(r[14]);
    }
}

/// Per frame: the rows of Car, then Pedestrian, then Cyclist, each in file order.
fn sequence_frames(data: &Path, detections: &str, seq: &str, n_frames: usize) -> Result<Vec<Frame>, Error> {
    let mut frames: Vec<Frame> = (0..n_frames).map(|_| Frame::default()).collect();
    for category in CATEGORIES {
        let path = data.join("detections").join(format!("{detections}_{category}")).join(format!("{seq}.txt"));
        for row in read_rows(&path)? {
            let f = row[0];
            if f < 0.0 || f.fract() != 0.0 || f as usize >= n_frames {
                return Err(format!("{}: frame {f} is outside the sequence's {n_frames} frames", path.display()).into());
            }
            frames[f as usize].push(category, &row);
        }
    }
    Ok(frames)
}

// -- the messages (sections 4, 5, 6) ------------------------------------------------------------

fn s(text: &str) -> Value {
    Value::from(text)
}

/// A float64 array map: little-endian C-order bytes as msgpack bin.
fn array(values: &[f64], shape: &[usize]) -> Value {
    let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let shape = shape.iter().map(|&n| Value::from(n as u64)).collect();
    Value::Map(vec![(s("dtype"), s("float64")), (s("shape"), Value::Array(shape)), (s("data"), Value::Binary(data))])
}

fn header(schema: &str, stream: &str, frame: i64, seq: u64, source: &str, frame_id: &str) -> Value {
    let stamp_ns = SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64;
    Value::Map(vec![
        (s("schema"), s(schema)),
        (s("version"), Value::from(1)),
        (s("stream"), s(stream)),
        (s("frame"), Value::from(frame)),
        (s("stamp_ns"), Value::from(stamp_ns)),
        (s("seq"), Value::from(seq)),
        (s("source"), s(source)),
        (s("frame_id"), s(frame_id)),
    ])
}

fn encode(message: Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, &message).expect("writing to a Vec cannot fail");
    out
}

fn detections_payload(stream: &str, frame: usize, seq: u64, source: &str, d: &Frame) -> Vec<u8> {
    let n = d.scores.len();
    encode(Value::Map(vec![
        (s("header"), header("mot3d.detections", stream, frame as i64, seq, source, "ego")),
        (s("boxes"), array(&d.boxes, &[n, 7])),
        (s("scores"), array(&d.scores, &[n])),
        (s("classes"), Value::Array(d.classes.iter().map(|c| s(c)).collect())),
        (s("bbox2d"), array(&d.bbox2d, &[n, 4])),
        (s("alpha"), array(&d.alpha, &[n])),
    ]))
}

fn end_of_stream_payload(stream: &str, source: &str, frames: usize, streams: &[String]) -> Vec<u8> {
    encode(Value::Map(vec![
        (s("header"), header("mot3d.end_of_stream", stream, -1, 0, source, "none")),
        (s("frames"), Value::from(frames as u64)),
        (s("streams"), Value::Array(streams.iter().map(|x| s(x)).collect())),
    ]))
}

// -- the bus (sections 2, 9, 12) ----------------------------------------------------------------

/// Section 2: client mode, the hub's endpoint, no multicast scouting, no shared memory.
fn client_config(endpoint: &str) -> Result<zenoh::Config, Error> {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"client\"")?;
    config.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))?;
    config.insert_json5("scouting/multicast/enabled", "false")?;
    config.insert_json5("transport/shared_memory/enabled", "false")?;
    Ok(config)
}

fn alive(session: &zenoh::Session, node: &str) -> Result<bool, Error> {
    let replies = session.liveliness().get(format!("mot/@alive/{node}")).timeout(Duration::from_secs(1)).wait()?;
    let mut found = false;
    while let Ok(reply) = replies.recv() {
        found |= reply.result().is_ok();
    }
    Ok(found)
}

fn wait_for(session: &zenoh::Session, nodes: &[String], timeout: f64) -> Result<(), Error> {
    let deadline = Instant::now() + Duration::from_secs_f64(timeout);
    let mut missing: Vec<String> = nodes.to_vec();
    loop {
        let mut still = Vec::new();
        for node in missing {
            if !alive(session, &node)? {
                still.push(node);
            }
        }
        missing = still;
        if missing.is_empty() {
            return Ok(());
        }
        if Instant::now() > deadline {
            return Err(format!("node(s) {} did not come up within {timeout:.0} s", missing.join(", ")).into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn run(args: Args) -> Result<(), Error> {
    let counts = frame_counts(&args.data)?;
    let seqs: Vec<String> = args.seqs.clone().unwrap_or_else(|| counts.keys().cloned().collect());
    let detections = args.detections.clone().unwrap_or_else(|| args.name.clone());
    let mut streams = Vec::new();
    for seq in &seqs {
        let n = *counts.get(seq).ok_or_else(|| format!("sequence {seq} is not in the seqmap of {}", args.data.display()))?;
        streams.push((seq.clone(), sequence_frames(&args.data, &detections, seq, n)?));
    }
    let session = zenoh::open(client_config(&args.endpoint)?).wait()?;
    let token = session.liveliness().declare_token(format!("mot/@alive/{}", args.name)).wait()?;
    let result = (|| -> Result<(), Error> {
        wait_for(&session, &args.wait_for, args.wait_timeout)?;
        for (seq, frames) in &streams {
            // RELIABLE is the default reliability; BLOCK is not the default congestion control
            let detections =
                session.declare_publisher(format!("mot/{seq}/detections/{}", args.name)).congestion_control(CongestionControl::Block).wait()?;
            for (f, frame) in frames.iter().enumerate() {
                detections.put(detections_payload(seq, f, f as u64, &args.name, frame)).wait()?; // seq per key = the frame here
            }
            let eos = session.declare_publisher(format!("mot/{seq}/eos/{}", args.name)).congestion_control(CongestionControl::Block).wait()?;
            eos.put(end_of_stream_payload(seq, &args.name, frames.len(), &seqs)).wait()?;
            println!("rust_detector: published {seq}: {} frames", frames.len());
        }
        // flush: the query ends once the hub routed everything sent before it
        let replies = session.get(format!("mot/@flush/{}", args.name)).timeout(Duration::from_secs(30)).wait()?;
        while replies.recv().is_ok() {}
        Ok(())
    })();
    token.undeclare().wait()?;
    session.close().wait()?;
    result
}

fn main() -> ExitCode {
    match parse_args().and_then(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("rust_detector: error: {err}");
            ExitCode::from(2)
        }
    }
}
