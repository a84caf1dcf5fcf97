//! MAVLink framing for the harness's links: an incremental decoder that drops and counts bad
//! input (garbage bytes, wrong CRCs, unknown or malformed messages, sequence gaps) and an
//! encoder that writes MAVLink 2 frames with a running sequence number.
//!
//! rust-mavlink's own readers resynchronise silently; the harness needs the counts, so it
//! scans frames itself and uses rust-mavlink for the CRC, the message tables and the payload
//! (de)serialisation.
//!
//! Also the one frame conversion the core's [`fahex_core::frames`] leaves to the message
//! builders: a rotation matrix to the quaternion the messages carry.

use std::collections::HashMap;

use fahex_core::frames::quat_to_ned_frd;
use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// The messages of the common dialect.
pub type Msg = MavMessage;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

/// Counters of one link, as the summary (`summary.json`, `links`) reports them; a counter
/// missing from a summary reads as zero.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct LinkStats {
    /// Bytes received.
    pub bytes_in: u64,
    /// Bytes sent.
    pub bytes_out: u64,
    /// Frames received with a valid CRC and payload.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Bytes dropped: outside any frame, or the start of a rejected candidate.
    pub garbage_bytes: u64,
    /// Candidates of a known message whose CRC did not match.
    pub crc_errors: u64,
    /// Candidates whose message id the common dialect does not define.
    pub unknown_messages: u64,
    /// Frames with a valid CRC whose payload did not parse (e.g. an invalid enum value).
    pub parse_errors: u64,
    /// Frames missing from the senders' sequence numbers.
    pub sequence_gaps: u64,
    /// Frames the harness could not send because the peer was not reading.
    pub tx_dropped: u64,
    /// Garbage written toward the peer by a link fault (`[[faults]]`), bytes (on a stream
    /// link also counted in `bytes_out` as it is written).
    pub injected_tx_bytes: u64,
    /// Garbage fed to this side's decoder by a link fault, bytes; part of `bytes_in` (and of
    /// `garbage_bytes` once dropped).
    pub injected_rx_bytes: u64,
}

impl LinkStats {
    /// Rejected frame candidates: CRC, unknown-message and parse errors.
    pub fn rx_errors(&self) -> u64 {
        self.crc_errors + self.unknown_messages + self.parse_errors
    }

    /// Frames lost or rejected on this link as the harness saw them: the rejected candidates,
    /// the frames missing from the sequence and the frames not sent.
    pub fn dropped_frames(&self) -> u64 {
        self.rx_errors() + self.sequence_gaps + self.tx_dropped
    }
}

/// Incremental MAVLink 1/2 frame decoder.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    pos: usize,
    last_seq: HashMap<(u32, u8), u8>,
    /// Bytes of whole frames taken from the input (parsed or not).
    frame_bytes: u64,
    pub stats: LinkStats,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.pos > 0 && self.pos == self.buf.len() {
            self.buf.clear();
            self.pos = 0;
        } else if self.pos > 4096 {
            self.buf.drain(..self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
        self.stats.bytes_in += bytes.len() as u64;
    }

    /// Bytes of the whole frames consumed so far, the ones whose payload did not parse
    /// included. With [`Decoder::buffered`] and the garbage count this accounts for every byte
    /// received: `bytes_in = garbage_bytes + frame_bytes + buffered`.
    pub fn frame_bytes(&self) -> u64 {
        self.frame_bytes
    }

    /// Bytes received but not yet consumed (the start of a frame still arriving).
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn skip(&mut self, n: usize) {
        self.pos += n;
        self.stats.garbage_bytes += n as u64;
    }

    /// Returns the next valid message, or `None` when more bytes are needed.
    pub fn next_message(&mut self) -> Option<(MavHeader, Msg)> {
        loop {
            let rest = &self.buf[self.pos..];
            let Some(start) = rest.iter().position(|b| *b == STX_V1 || *b == STX_V2) else {
                let n = rest.len();
                self.skip(n);
                return None;
            };
            if start > 0 {
                self.skip(start);
                continue;
            }
            let v2 = rest[0] == STX_V2;
            let hdr = if v2 { 10 } else { 6 };
            if rest.len() < hdr {
                return None;
            }
            let len = usize::from(rest[1]);
            let signed = v2 && rest[2] & IFLAG_SIGNED != 0;
            if v2 && rest[2] & !IFLAG_SIGNED != 0 {
                // Unsupported incompatibility flags: not a frame we can read.
                self.skip(1);
                continue;
            }
            let total = hdr + len + 2 + if signed { SIGNATURE_LEN } else { 0 };
            if rest.len() < total {
                return None;
            }
            let (seq, sys, comp, id) = if v2 {
                (
                    rest[4],
                    u32::from(rest[5]),
                    rest[6],
                    u32::from_le_bytes([rest[7], rest[8], rest[9], 0]),
                )
            } else {
                (rest[2], u32::from(rest[3]), rest[4], u32::from(rest[5]))
            };
            let crc_got = u16::from_le_bytes([rest[hdr + len], rest[hdr + len + 1]]);
            let known = Msg::default_message_from_id(id).is_some();
            if !known {
                self.stats.unknown_messages += 1;
                self.skip(1);
                continue;
            }
            let crc = mavlink::calculate_crc(&rest[1..hdr + len], Msg::extra_crc(id));
            if crc != crc_got {
                self.stats.crc_errors += 1;
                self.skip(1);
                continue;
            }
            let version = if v2 {
                MavlinkVersion::V2
            } else {
                MavlinkVersion::V1
            };
            let parsed = Msg::parse(version, id, &rest[hdr..hdr + len]);
            self.pos += total;
            self.frame_bytes += total as u64;
            match parsed {
                Ok(msg) => {
                    self.stats.frames_in += 1;
                    if let Some(prev) = self.last_seq.insert((sys, comp), seq) {
                        let gap = seq.wrapping_sub(prev).wrapping_sub(1);
                        // A large "gap" is a restart or reordering, not 200 lost frames.
                        if gap < 128 {
                            self.stats.sequence_gaps += u64::from(gap);
                        }
                    }
                    let header = MavHeader {
                        system_id: sys,
                        component_id: comp,
                        sequence: seq,
                    };
                    return Some((header, msg));
                }
                Err(_) => {
                    self.stats.parse_errors += 1;
                }
            }
        }
    }
}

/// MAVLink 2 encoder for one component.
#[derive(Debug, Clone)]
pub struct Encoder {
    pub system_id: u8,
    pub component_id: u8,
    seq: u8,
}

impl Encoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
        }
    }

    /// Appends one MAVLink 2 frame of `msg` to `out`.
    pub fn encode(&mut self, msg: &Msg, out: &mut Vec<u8>) {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg(out, header, msg);
    }
}

/// The attitude quaternion `[w, x, y, z]` of ATTITUDE_QUATERNION, ATT_POS_MOCAP and
/// SET_ATTITUDE_TARGET (FRD → NED) for the world attitude `r` (body → world, z-up; a rotation
/// matrix), with `w ≥ 0`.
pub fn attitude_quaternion(r: &Matrix3<f64>) -> [f32; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let q = quat_to_ned_frd([q.w, q.i, q.j, q.k]);
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|x| (s * x) as f32)
}

/// Encodes `msg` as a single MAVLink 2 frame.
pub fn frame(enc: &mut Encoder, msg: &Msg) -> Vec<u8> {
    let mut v = Vec::with_capacity(64);
    enc.encode(msg, &mut v);
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::frames::{quat_from_ned_frd, rot_to_ned_frd};
    use fahex_core::lie::{exp_so3, rot_z};
    use mavlink::dialects::common::{HEARTBEAT_DATA, STATUSTEXT_DATA};
    use nalgebra::{Quaternion, Vector3};

    /// The world attitude of a message quaternion, through the core's conversion.
    fn rotation_of(q: [f32; 4]) -> Matrix3<f64> {
        let q = quat_from_ned_frd(q.map(f64::from));
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner()
    }

    #[test]
    fn attitude_quaternion_is_the_ned_frd_attitude() {
        assert_eq!(
            attitude_quaternion(&Matrix3::identity()),
            [1.0, 0.0, 0.0, 0.0]
        );
        // A yaw of +0.5 rad about world z-up (towards west) is -0.5 rad about NED down.
        let q = attitude_quaternion(&rot_z(0.5));
        assert!((q[0] - 0.25f32.cos()).abs() < 1e-7 && (q[3] + 0.25f32.sin()).abs() < 1e-7);
        // Round trips, the half turn included; the quaternion is the matrix Rx(π)·R·Rx(π).
        let pi = core::f64::consts::PI;
        for w in [
            Vector3::new(0.4, -0.3, 2.2),
            Vector3::new(pi, 0.0, 0.0),
            Vector3::new(0.0, 0.0, pi),
            Vector3::new(1.0, 2.0, -2.0).normalize() * (pi - 1e-9),
        ] {
            let r = exp_so3(&w);
            let q = attitude_quaternion(&r);
            assert!(q[0] >= 0.0);
            assert!((rotation_of(q) - r).norm() < 1e-6, "{w:?}");
            let qn = q.map(f64::from);
            let m = UnitQuaternion::from_quaternion(Quaternion::new(qn[0], qn[1], qn[2], qn[3]))
                .to_rotation_matrix()
                .into_inner();
            assert!((m - rot_to_ned_frd(&r)).norm() < 1e-6, "{w:?}");
        }
    }

    fn hb() -> Msg {
        Msg::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn text(s: &str) -> Msg {
        Msg::STATUSTEXT(STATUSTEXT_DATA {
            text: s.into(),
            ..STATUSTEXT_DATA::default()
        })
    }

    #[test]
    fn round_trip_byte_by_byte() {
        let mut enc = Encoder::new(3, 7);
        let mut bytes = Vec::new();
        enc.encode(&hb(), &mut bytes);
        enc.encode(&text("hello"), &mut bytes);
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        for b in &bytes {
            dec.push(&[*b]);
            while let Some(m) = dec.next_message() {
                got.push(m);
            }
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].0.system_id, 3);
        assert_eq!(got[0].0.component_id, 7);
        assert_eq!(got[1].1, text("hello"));
        assert_eq!(dec.stats.garbage_bytes, 0);
        assert_eq!(dec.stats.frames_in, 2);
    }

    #[test]
    fn garbage_and_bad_crc_are_dropped_and_counted() {
        let mut enc = Encoder::new(1, 1);
        let mut bytes = vec![0x00, 0x11, 0x22];
        enc.encode(&hb(), &mut bytes);
        let mut bad = frame(&mut enc, &text("corrupt"));
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        bytes.extend_from_slice(&bad);
        enc.encode(&text("after"), &mut bytes);
        let mut dec = Decoder::new();
        dec.push(&bytes);
        let mut got = Vec::new();
        while let Some(m) = dec.next_message() {
            got.push(m.1);
        }
        assert_eq!(got, vec![hb(), text("after")]);
        assert_eq!(dec.stats.crc_errors, 1);
        assert_eq!(dec.stats.garbage_bytes, 3 + bad.len() as u64);
        // The corrupted frame's sequence number is missing from the stream.
        assert_eq!(dec.stats.sequence_gaps, 1);
    }

    #[test]
    fn random_noise_never_yields_a_message_and_does_not_block_resync() {
        let mut rng = crate::rng::Rng::new(11);
        let mut noise: Vec<u8> = (0..5000).map(|_| rng.next_u64() as u8).collect();
        let mut enc = Encoder::new(1, 1);
        enc.encode(&text("ok"), &mut noise);
        for _ in 0..20 {
            enc.encode(&hb(), &mut noise);
        }
        let mut dec = Decoder::new();
        dec.push(&noise);
        let mut got = Vec::new();
        while let Some(m) = dec.next_message() {
            got.push(m.1);
        }
        // A stray frame start inside the noise can only hold the real frame back, not lose it.
        assert!(got.contains(&text("ok")));
        assert!(dec.stats.garbage_bytes > 4000);
    }
}
