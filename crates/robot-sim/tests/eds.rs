//! The committed EDS files against the simulated nodes: every object a file declares exists on
//! the node of that kind, with the file's access type and default, read through the node's own
//! SDO server as another master would read it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use canopen::sdo::{Progress, SdoClient};
use robot_sim::nodes::{NodeKind, SimNode};

const NODE: u8 = 0x10;

/// One variable of an EDS: its access type and default value as written.
#[derive(Debug)]
struct Declared {
    access: String,
    default: String,
    data_type: u16,
}

/// The variables of an EDS file, by (index, sub-index): each `[XXXX]` of object type VAR
/// (sub-index 0) and each `[XXXXsubY]`.
fn declared(text: &str) -> BTreeMap<(u16, u8), Declared> {
    let mut sections: Vec<(String, BTreeMap<String, String>)> = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with(';') || line.is_empty() {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            sections.push((name.to_owned(), BTreeMap::new()));
        } else if let (Some((k, v)), Some(s)) = (line.split_once('='), sections.last_mut()) {
            s.1.insert(k.to_owned(), v.to_owned());
        }
    }
    let mut out = BTreeMap::new();
    for (name, keys) in sections {
        let (index, sub) = match name.split_once("sub") {
            Some((i, s)) => (i.to_owned(), s.parse::<u8>().ok()),
            None => (name.clone(), Some(0)),
        };
        let (Ok(index), Some(sub)) = (u16::from_str_radix(&index, 16), sub) else {
            continue;
        };
        if keys.get("ObjectType").map(String::as_str) != Some("0x7") {
            continue;
        }
        let data_type = u16::from_str_radix(keys["DataType"].trim_start_matches("0x"), 16).unwrap();
        out.insert(
            (index, sub),
            Declared {
                access: keys["AccessType"].to_lowercase(),
                default: keys["DefaultValue"].clone(),
                data_type,
            },
        );
    }
    out
}

/// A default as the node should hold it: a number (`$NODEID+` added) or a string's bytes.
fn expected(d: &Declared) -> Vec<u8> {
    if d.data_type == 0x0009 {
        return d.default.as_bytes().to_vec();
    }
    let (node, rest) = match d.default.strip_prefix("$NODEID+") {
        Some(r) => (u64::from(NODE), r),
        None => (0, d.default.as_str()),
    };
    let v = match rest.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16).unwrap(),
        None => rest.parse::<i64>().unwrap() as u64,
    } + node;
    let size = match d.data_type {
        0x0001 | 0x0002 | 0x0005 => 1,
        0x0003 | 0x0006 => 2,
        _ => 4,
    };
    v.to_le_bytes()[..size].to_vec()
}

/// Reads `index:sub` from the node through its SDO server.
fn upload(node: &mut SimNode, index: u16, sub: u8) -> Result<Vec<u8>, String> {
    let mut client = SdoClient::new(NODE).unwrap();
    let mut ask = client.upload(index, sub).unwrap();
    for _ in 0..64 {
        let mut answers = Vec::new();
        node.on_frame(&ask, 0, &mut |f| answers.push(f));
        let answer = answers
            .into_iter()
            .find(|f| f.id == canopen::cob::SDO_TX + u16::from(NODE))
            .ok_or("no answer")?;
        match client.on_frame(&answer).map_err(|e| e.to_string())? {
            Some(Progress::Send(next)) => ask = next,
            Some(Progress::Done) => return Ok(client.data().to_vec()),
            None => return Err("not an answer".into()),
        }
    }
    Err("no end".into())
}

/// A node of `kind` as a master finds it after its reset, pre-operational.
fn node(kind: NodeKind) -> SimNode {
    let mut n = SimNode::new(NODE, kind).unwrap();
    n.on_frame(
        &canopen::nmt::NmtCommand::ResetNode.frame(0),
        0,
        &mut |_| {},
    );
    n
}

#[test]
fn every_object_an_eds_declares_is_on_its_simulated_node_with_its_access_and_default() {
    for (file, kind) in [
        ("vcr_valve_drive.eds", NodeKind::Valve),
        ("vcr_linear_encoder.eds", NodeKind::LinearEncoder),
        ("vcr_rotary_encoder.eds", NodeKind::RotaryEncoder),
        ("vcr_inclinometer.eds", NodeKind::Inclinometer),
    ] {
        let path = format!("{}/../../assets/eds/{file}", env!("CARGO_MANIFEST_DIR"));
        let objects = declared(&std::fs::read_to_string(&path).unwrap());
        assert!(objects.len() > 20, "{file}: {}", objects.len());
        let mut n = node(kind);
        let mut wrong = Vec::new();
        for ((index, sub), d) in &objects {
            let at = format!("{file} {index:#06x}:{sub}");
            let writable = n.objects.access(*index, *sub);
            let string = n.objects.string_access(*index, *sub);
            let Some(writable) = writable.or(string) else {
                wrong.push(format!("{at}: missing"));
                continue;
            };
            // rww and rwr are read-write objects mapped to PDOs.
            if writable != (d.access.starts_with("rw") || d.access == "wo") {
                wrong.push(format!("{at}: access {} but writable {writable}", d.access));
            }
            // A serial number is the device's own; the file's is a placeholder.
            if (*index, *sub) == (0x1018, 4) {
                continue;
            }
            match upload(&mut n, *index, *sub) {
                Ok(v) if v == expected(d) => {}
                Ok(v) => wrong.push(format!("{at}: {v:02x?}, the file says {}", d.default)),
                Err(e) => wrong.push(format!("{at}: {e}")),
            }
        }
        assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    }
}
