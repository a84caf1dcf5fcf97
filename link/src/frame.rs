//! MAVLink framing: finding frames in a byte stream, checking them (CRC, signature, sender)
//! and encoding outgoing messages (optionally signed).
//!
//! Every byte that does not end up in an accepted frame is counted: garbage between frames,
//! frames with a wrong CRC, truncated frames, unknown messages, payloads that do not parse,
//! unsupported flags, unsigned or badly signed frames where signing is required, and frames
//! from senders that are not allowed. Nothing here allocates per frame except the signature
//! replay table of the signing state (one entry per signing stream).

use std::sync::atomic::{AtomicU32, Ordering};

use mavlink::dialects::common::MavMessage;
use mavlink::{
    MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, SigningConfig,
    SigningData, MAV_STX, MAV_STX_V2,
};

/// Largest MAVLink frame (v2, 255-byte payload, signed).
pub const MAX_FRAME: usize = 280;
const V2_SIGNED: u8 = 0x01;
const V2_HEADER: usize = 10; // STX..msgid
const V1_HEADER: usize = 6;
const SIGNATURE: usize = 13;

/// Why a frame (or bytes) were dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drop {
    /// Bytes outside any frame.
    Garbage,
    /// A complete frame whose checksum is wrong.
    Crc,
    /// A frame cut off (end of datagram).
    Truncated,
    /// A message id the common dialect does not know.
    UnknownMessage,
    /// A known message whose payload does not parse (bad enum value, too long).
    Parse,
    /// Incompatibility flags other than "signed".
    UnsupportedFlags,
    /// Unsigned (or MAVLink 1) frame on a link that requires signing.
    Unsigned,
    /// Signature wrong or replayed.
    BadSignature,
    /// Datagram from a source address that is not allowed.
    WrongSource,
    /// Sender system/component not allowed on this link.
    WrongSender,
    /// A valid message that this link does not expect.
    Unexpected,
    /// An inbound queue was full (the consumer is behind).
    QueueFull,
}

/// Counters of dropped input, shared between an I/O thread and the control loop.
#[derive(Debug, Default)]
pub struct RxCounters {
    pub accepted: AtomicU32,
    pub garbage_bytes: AtomicU32,
    pub crc: AtomicU32,
    pub truncated: AtomicU32,
    pub unknown_message: AtomicU32,
    pub parse: AtomicU32,
    pub unsupported_flags: AtomicU32,
    pub unsigned: AtomicU32,
    pub bad_signature: AtomicU32,
    pub wrong_source: AtomicU32,
    pub wrong_sender: AtomicU32,
    pub unexpected: AtomicU32,
    pub queue_full: AtomicU32,
    /// Outgoing frames dropped because the writer was behind or the link failed.
    pub tx_dropped: AtomicU32,
}

/// A plain copy of [`RxCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RxSnapshot {
    pub accepted: u32,
    pub garbage_bytes: u32,
    pub crc: u32,
    pub truncated: u32,
    pub unknown_message: u32,
    pub parse: u32,
    pub unsupported_flags: u32,
    pub unsigned: u32,
    pub bad_signature: u32,
    pub wrong_source: u32,
    pub wrong_sender: u32,
    pub unexpected: u32,
    pub queue_full: u32,
    pub tx_dropped: u32,
}

impl RxSnapshot {
    /// Frames rejected for security reasons (source, sender, signature).
    pub fn security_rejects(&self) -> u32 {
        self.unsigned
            .saturating_add(self.bad_signature)
            .saturating_add(self.wrong_source)
            .saturating_add(self.wrong_sender)
    }

    /// Frames (or garbage runs) rejected as malformed.
    pub fn malformed(&self) -> u32 {
        self.crc
            .saturating_add(self.truncated)
            .saturating_add(self.unknown_message)
            .saturating_add(self.parse)
            .saturating_add(self.unsupported_flags)
            .saturating_add(u32::from(self.garbage_bytes > 0))
    }

    /// Component-wise sum.
    pub fn add(&self, o: &RxSnapshot) -> RxSnapshot {
        RxSnapshot {
            accepted: self.accepted.saturating_add(o.accepted),
            garbage_bytes: self.garbage_bytes.saturating_add(o.garbage_bytes),
            crc: self.crc.saturating_add(o.crc),
            truncated: self.truncated.saturating_add(o.truncated),
            unknown_message: self.unknown_message.saturating_add(o.unknown_message),
            parse: self.parse.saturating_add(o.parse),
            unsupported_flags: self.unsupported_flags.saturating_add(o.unsupported_flags),
            unsigned: self.unsigned.saturating_add(o.unsigned),
            bad_signature: self.bad_signature.saturating_add(o.bad_signature),
            wrong_source: self.wrong_source.saturating_add(o.wrong_source),
            wrong_sender: self.wrong_sender.saturating_add(o.wrong_sender),
            unexpected: self.unexpected.saturating_add(o.unexpected),
            queue_full: self.queue_full.saturating_add(o.queue_full),
            tx_dropped: self.tx_dropped.saturating_add(o.tx_dropped),
        }
    }
}

impl RxCounters {
    /// Counts one drop (`n` bytes for [`Drop::Garbage`], one frame otherwise).
    pub fn count(&self, d: Drop, n: u32) {
        let c = match d {
            Drop::Garbage => &self.garbage_bytes,
            Drop::Crc => &self.crc,
            Drop::Truncated => &self.truncated,
            Drop::UnknownMessage => &self.unknown_message,
            Drop::Parse => &self.parse,
            Drop::UnsupportedFlags => &self.unsupported_flags,
            Drop::Unsigned => &self.unsigned,
            Drop::BadSignature => &self.bad_signature,
            Drop::WrongSource => &self.wrong_source,
            Drop::WrongSender => &self.wrong_sender,
            Drop::Unexpected => &self.unexpected,
            Drop::QueueFull => &self.queue_full,
        };
        c.fetch_add(n, Ordering::Relaxed);
    }

    pub fn count_accepted(&self) {
        self.accepted.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count_tx_dropped(&self) {
        self.tx_dropped.fetch_add(1, Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> RxSnapshot {
        let l = |a: &AtomicU32| a.load(Ordering::Relaxed);
        RxSnapshot {
            accepted: l(&self.accepted),
            garbage_bytes: l(&self.garbage_bytes),
            crc: l(&self.crc),
            truncated: l(&self.truncated),
            unknown_message: l(&self.unknown_message),
            parse: l(&self.parse),
            unsupported_flags: l(&self.unsupported_flags),
            unsigned: l(&self.unsigned),
            bad_signature: l(&self.bad_signature),
            wrong_source: l(&self.wrong_source),
            wrong_sender: l(&self.wrong_sender),
            unexpected: l(&self.unexpected),
            queue_full: l(&self.queue_full),
            tx_dropped: l(&self.tx_dropped),
        }
    }
}

/// Which senders a link accepts.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum SenderFilter {
    /// Anyone.
    #[default]
    Any,
    /// Only these system ids (any component).
    Systems(Vec<u8>),
    /// Only this system and component.
    Exact { system_id: u8, component_id: u8 },
}

impl SenderFilter {
    pub fn allows(&self, h: &MavHeader) -> bool {
        match self {
            SenderFilter::Any => true,
            SenderFilter::Systems(s) => u8::try_from(h.system_id).is_ok_and(|id| s.contains(&id)),
            SenderFilter::Exact {
                system_id,
                component_id,
            } => h.system_id == u32::from(*system_id) && h.component_id == *component_id,
        }
    }
}

/// Checks applied to each complete frame.
pub struct FrameCheck {
    /// Signing state; when set, only correctly signed MAVLink 2 frames pass.
    signing: Option<SigningData>,
    pub senders: SenderFilter,
}

impl FrameCheck {
    pub fn new(senders: SenderFilter, signing_key: Option<[u8; 32]>, link_id: u8) -> Self {
        Self {
            signing: signing_key
                .map(|k| SigningData::from_config(SigningConfig::new(k, link_id, true, false))),
            senders,
        }
    }

    pub fn requires_signing(&self) -> bool {
        self.signing.is_some()
    }
}

/// Incremental frame finder over a byte stream (serial, TCP) or datagrams (UDP).
pub struct FrameParser {
    buf: [u8; 2 * MAX_FRAME],
    len: usize,
}

impl Default for FrameParser {
    fn default() -> Self {
        Self::new()
    }
}

/// A decoded, checked frame.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub header: MavHeader,
    pub message: MavMessage,
    pub version: MavlinkVersion,
    pub signed: bool,
}

fn frame_len(head: &[u8]) -> Option<usize> {
    match head[0] {
        MAV_STX_V2 if head.len() >= 3 => {
            let signed = head[2] & V2_SIGNED != 0;
            Some(V2_HEADER + head[1] as usize + 2 + if signed { SIGNATURE } else { 0 })
        }
        MAV_STX if head.len() >= 2 => Some(V1_HEADER + head[1] as usize + 2),
        _ => None,
    }
}

impl FrameParser {
    pub fn new() -> Self {
        Self {
            buf: [0; 2 * MAX_FRAME],
            len: 0,
        }
    }

    /// Feeds bytes of a stream; calls `on_frame` for each accepted frame. A partial frame at
    /// the end is kept for the next call.
    pub fn push_stream(
        &mut self,
        bytes: &[u8],
        check: &FrameCheck,
        counters: &RxCounters,
        on_frame: &mut dyn FnMut(Decoded),
    ) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let room = self.buf.len() - self.len;
            let n = room.min(rest.len());
            self.buf[self.len..self.len + n].copy_from_slice(&rest[..n]);
            self.len += n;
            rest = &rest[n..];
            self.drain(check, counters, on_frame, false);
        }
    }

    /// Feeds one datagram: every frame must be complete inside it; leftovers count as
    /// truncated and are discarded.
    pub fn push_datagram(
        &mut self,
        bytes: &[u8],
        check: &FrameCheck,
        counters: &RxCounters,
        on_frame: &mut dyn FnMut(Decoded),
    ) {
        self.len = 0;
        let mut rest = bytes;
        while !rest.is_empty() {
            let room = self.buf.len() - self.len;
            let n = room.min(rest.len());
            self.buf[self.len..self.len + n].copy_from_slice(&rest[..n]);
            self.len += n;
            rest = &rest[n..];
            self.drain(check, counters, on_frame, rest.is_empty());
        }
        self.len = 0;
    }

    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn drain(
        &mut self,
        check: &FrameCheck,
        counters: &RxCounters,
        on_frame: &mut dyn FnMut(Decoded),
        end_of_datagram: bool,
    ) {
        loop {
            // Skip to the next start marker.
            let start = self.buf[..self.len]
                .iter()
                .position(|b| *b == MAV_STX_V2 || *b == MAV_STX);
            match start {
                None => {
                    if self.len > 0 {
                        counters.count(Drop::Garbage, self.len as u32);
                    }
                    self.len = 0;
                    return;
                }
                Some(0) => {}
                Some(s) => {
                    counters.count(Drop::Garbage, s as u32);
                    self.consume(s);
                }
            }
            let need = match frame_len(&self.buf[..self.len]) {
                Some(n) => n,
                None => {
                    if end_of_datagram {
                        counters.count(Drop::Truncated, 1);
                        self.len = 0;
                    }
                    return;
                }
            };
            if self.len < need {
                if end_of_datagram {
                    counters.count(Drop::Truncated, 1);
                    self.len = 0;
                }
                return;
            }
            match self.check_frame(need, check) {
                Ok(d) => {
                    counters.count_accepted();
                    self.consume(need);
                    on_frame(d);
                }
                Err(d @ (Drop::Crc | Drop::UnknownMessage)) => {
                    // Not a frame after all (a false start marker) or corrupted: its length
                    // cannot be trusted, so resynchronise one byte later.
                    counters.count(d, 1);
                    self.consume(1);
                }
                Err(d) => {
                    counters.count(d, 1);
                    self.consume(need);
                }
            }
        }
    }

    fn check_frame(&self, len: usize, check: &FrameCheck) -> Result<Decoded, Drop> {
        let bytes = &self.buf[..len];
        if bytes[0] == MAV_STX_V2 {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice()[..len].copy_from_slice(bytes);
            let flags = raw.incompatibility_flags();
            let id = raw.message_id();
            let known = MavMessage::default_message_from_id(id).is_some();
            if flags & !V2_SIGNED != 0 {
                // Unknown incompatibility flags: the frame cannot be interpreted.
                return if known && raw.has_valid_crc::<MavMessage>() {
                    Err(Drop::UnsupportedFlags)
                } else {
                    Err(Drop::Crc)
                };
            }
            if !known {
                return Err(Drop::UnknownMessage);
            }
            if !raw.has_valid_crc::<MavMessage>() {
                return Err(Drop::Crc);
            }
            let signed = flags & V2_SIGNED != 0;
            if let Some(s) = &check.signing {
                if !signed {
                    return Err(Drop::Unsigned);
                }
                if !s.verify_signature(&raw) {
                    return Err(Drop::BadSignature);
                }
            }
            let header = MavHeader {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            };
            accept(check, header, MavlinkVersion::V2, id, raw.payload(), signed)
        } else {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.as_mut_slice()[..len].copy_from_slice(bytes);
            let id = u32::from(raw.message_id());
            if MavMessage::default_message_from_id(id).is_none() {
                return Err(Drop::UnknownMessage);
            }
            if !raw.has_valid_crc::<MavMessage>() {
                return Err(Drop::Crc);
            }
            if check.signing.is_some() {
                return Err(Drop::Unsigned);
            }
            let header = MavHeader {
                system_id: u32::from(raw.system_id()),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            };
            accept(check, header, MavlinkVersion::V1, id, raw.payload(), false)
        }
    }
}

/// The last checks of a frame of either version: the sender, then the payload.
fn accept(
    check: &FrameCheck,
    header: MavHeader,
    version: MavlinkVersion,
    id: u32,
    payload: &[u8],
    signed: bool,
) -> Result<Decoded, Drop> {
    if !check.senders.allows(&header) {
        return Err(Drop::WrongSender);
    }
    let message = MavMessage::parse(version, id, payload).map_err(|_| Drop::Parse)?;
    Ok(Decoded {
        header,
        message,
        version,
        signed,
    })
}

/// Encodes outgoing MAVLink 2 frames with a sequence counter, signed when a key is set.
pub struct Encoder {
    pub system_id: u8,
    pub component_id: u8,
    seq: u8,
    signing: Option<SigningData>,
}

impl Encoder {
    pub fn new(
        system_id: u8,
        component_id: u8,
        signing_key: Option<[u8; 32]>,
        link_id: u8,
    ) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
            signing: signing_key
                .map(|k| SigningData::from_config(SigningConfig::new(k, link_id, true, false))),
        }
    }

    /// Encodes `msg` into a raw frame; `raw_bytes()` of the result is what goes on the wire.
    pub fn encode(&mut self, msg: &MavMessage) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signing {
            Some(s) => {
                raw.serialize_message_for_signing(header, msg);
                s.sign_message(&mut raw);
            }
            None => raw.serialize_message(header, msg),
        }
        raw
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, PARAM_VALUE_DATA};

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn collect(
        p: &mut FrameParser,
        chunks: &[&[u8]],
        check: &FrameCheck,
        c: &RxCounters,
    ) -> Vec<Decoded> {
        let mut out = Vec::new();
        for ch in chunks {
            p.push_stream(ch, check, c, &mut |d| out.push(d));
        }
        out
    }

    #[test]
    fn stream_split_anywhere_and_garbage_between_frames() {
        let mut enc = Encoder::new(1, 1, None, 0);
        let mut bytes = vec![0x00, 0x13, 0x37];
        for _ in 0..3 {
            bytes.extend_from_slice(enc.encode(&hb()).raw_bytes());
            bytes.extend_from_slice(&[0xAA, 0x55]);
        }
        for split in 1..bytes.len() {
            let c = RxCounters::default();
            let mut p = FrameParser::new();
            let check = FrameCheck::new(SenderFilter::Any, None, 0);
            let (a, b) = bytes.split_at(split);
            let out = collect(&mut p, &[a, b], &check, &c);
            assert_eq!(out.len(), 3, "split {split}");
            assert_eq!(out[2].header.sequence, 2);
            assert_eq!(c.snapshot().garbage_bytes, 9, "split {split}");
        }
    }

    #[test]
    fn crc_errors_truncation_and_unknown_ids_are_counted() {
        let mut enc = Encoder::new(1, 1, None, 0);
        let good = enc.encode(&hb()).raw_bytes().to_vec();
        let mut bad = good.clone();
        let n = bad.len();
        bad[n - 1] ^= 0xFF; // checksum
        let c = RxCounters::default();
        let check = FrameCheck::new(SenderFilter::Any, None, 0);
        let mut p = FrameParser::new();
        let mut got = 0;
        p.push_datagram(&bad, &check, &c, &mut |_| got += 1);
        p.push_datagram(&good[..good.len() - 3], &check, &c, &mut |_| got += 1);
        // Unknown message id 0xFFFFFF.
        let mut unk = good.clone();
        unk[7] = 0xFF;
        unk[8] = 0xFF;
        unk[9] = 0xFF;
        p.push_datagram(&unk, &check, &c, &mut |_| got += 1);
        p.push_datagram(&good, &check, &c, &mut |_| got += 1);
        let s = c.snapshot();
        assert_eq!(got, 1);
        assert_eq!(s.accepted, 1);
        assert_eq!(s.crc, 1);
        assert_eq!(s.truncated, 1);
        assert_eq!(s.unknown_message, 1);
    }

    #[test]
    fn signing_round_trip_and_rejections() {
        let key = [7u8; 32];
        let mut signed = Encoder::new(255, 190, Some(key), 3);
        let mut plain = Encoder::new(255, 190, None, 0);
        let mut wrong = Encoder::new(255, 190, Some([8u8; 32]), 3);
        let check = FrameCheck::new(SenderFilter::Systems(vec![255]), Some(key), 0);
        let c = RxCounters::default();
        let mut p = FrameParser::new();
        let mut got = Vec::new();
        let f1 = signed.encode(&hb()).raw_bytes().to_vec();
        p.push_datagram(&f1, &check, &c, &mut |d| got.push(d));
        // Replaying the same signed frame is rejected (timestamp not newer).
        p.push_datagram(&f1, &check, &c, &mut |d| got.push(d));
        p.push_datagram(plain.encode(&hb()).raw_bytes(), &check, &c, &mut |d| {
            got.push(d)
        });
        p.push_datagram(wrong.encode(&hb()).raw_bytes(), &check, &c, &mut |d| {
            got.push(d)
        });
        p.push_datagram(signed.encode(&hb()).raw_bytes(), &check, &c, &mut |d| {
            got.push(d)
        });
        assert_eq!(got.len(), 2);
        assert!(got.iter().all(|d| d.signed));
        let s = c.snapshot();
        assert_eq!((s.unsigned, s.bad_signature), (1, 2));
        assert_eq!(s.security_rejects(), 3);
    }

    #[test]
    fn sender_filters() {
        let check = FrameCheck::new(
            SenderFilter::Exact {
                system_id: 1,
                component_id: 1,
            },
            None,
            0,
        );
        let c = RxCounters::default();
        let mut p = FrameParser::new();
        let mut n = 0;
        let mut other = Encoder::new(1, 2, None, 0);
        let mut ll = Encoder::new(1, 1, None, 0);
        p.push_datagram(other.encode(&hb()).raw_bytes(), &check, &c, &mut |_| n += 1);
        p.push_datagram(ll.encode(&hb()).raw_bytes(), &check, &c, &mut |_| n += 1);
        assert_eq!(n, 1);
        assert_eq!(c.snapshot().wrong_sender, 1);
        // Several frames in one datagram.
        let mut two = ll.encode(&hb()).raw_bytes().to_vec();
        two.extend_from_slice(
            ll.encode(&MavMessage::PARAM_VALUE(PARAM_VALUE_DATA::default()))
                .raw_bytes(),
        );
        p.push_datagram(&two, &check, &c, &mut |_| n += 1);
        assert_eq!(n, 3);
    }

    #[test]
    fn random_bytes_never_panic_and_are_counted() {
        let check = FrameCheck::new(SenderFilter::Any, None, 0);
        let c = RxCounters::default();
        let mut p = FrameParser::new();
        let mut x: u64 = 0x1234_5678;
        let mut buf = [0u8; 997];
        for _ in 0..50 {
            for b in buf.iter_mut() {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = (x >> 24) as u8;
            }
            p.push_stream(&buf, &check, &c, &mut |_| {});
            p.push_datagram(&buf[..301], &check, &c, &mut |_| {});
        }
        let s = c.snapshot();
        assert!(s.garbage_bytes > 0 && s.malformed() > 0);
    }
}
