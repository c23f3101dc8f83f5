//! Pure H.264 Annex-B reassembly: Tello UDP datagrams in, complete access units out.
//!
//! The drone sends a raw Annex-B elementary stream cut into 1460-byte datagrams, the last
//! datagram of every frame shorter, and SPS and PPS each in their own short datagram before every
//! IDR. [`Reassembler`] turns that into self-contained access units ([`AccessUnit`]) with **zero
//! added delay**: a short datagram ends the frame at once, and NAL parsing (a new AUD/SEI/SPS/PPS,
//! or a slice with `first_mb_in_slice == 0`) finds the boundary of a frame whose size is an exact
//! multiple of 1460 as soon as the next frame's first datagram arrives. Parameter sets are
//! remembered and put in front of every IDR; nothing is emitted before the first IDR or after a
//! detected loss until the next IDR ([`Reassembler::resync`]). No I/O and no clocks here: the
//! arrival time is an argument of any `Copy` type (normally [`std::time::Instant`]).

use std::time::Instant;

/// Datagram payload size of the Tello video stream; every datagram of a frame but the last has it.
pub const TELLO_DATAGRAM_SIZE: usize = 1460;

/// Default upper bound for one access unit (1 MiB); bigger means corruption.
pub const DEFAULT_MAX_AU_BYTES: usize = 1 << 20;

/// H.264 NAL unit types used here (ITU-T H.264 table 7-1).
pub mod nal_type {
    /// Coded slice of a non-IDR picture.
    pub const SLICE: u8 = 1;
    /// Coded slice data partition A.
    pub const PARTITION_A: u8 = 2;
    /// Coded slice of an IDR picture.
    pub const IDR: u8 = 5;
    /// Supplemental enhancement information.
    pub const SEI: u8 = 6;
    /// Sequence parameter set.
    pub const SPS: u8 = 7;
    /// Picture parameter set.
    pub const PPS: u8 = 8;
    /// Access unit delimiter.
    pub const AUD: u8 = 9;
}

/// How the reassembler delimits frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ReassemblerConfig {
    /// Full datagram size (1460 for the Tello). A datagram shorter than this ends the current
    /// frame immediately, and every frame must start at the beginning of a datagram. `None`
    /// treats the input as a plain byte stream (e.g. a raw `.h264` file): boundaries come from NAL
    /// parsing only, so the last access unit is emitted by the next one or by `flush`.
    pub datagram_size: Option<usize>,
    /// An access unit larger than this is treated as corruption (dropped, then resync).
    pub max_au_bytes: usize,
    /// After a damaged access unit (lost first datagram or first slice), drop only that unit
    /// and stay in sync instead of waiting for the next IDR; the decoder conceals the missing
    /// picture. For flight on a lossy link (with the decode worker's `publish_damaged`); off by
    /// default, where a loss costs the frames up to the next IDR and nothing damaged comes out.
    pub lenient: bool,
}

impl Default for ReassemblerConfig {
    fn default() -> Self {
        Self {
            datagram_size: Some(TELLO_DATAGRAM_SIZE),
            max_au_bytes: DEFAULT_MAX_AU_BYTES,
            lenient: false,
        }
    }
}

impl ReassemblerConfig {
    /// Configuration for a stream without datagram framing (a raw Annex-B file or byte pipe).
    #[must_use]
    pub fn byte_stream() -> Self {
        Self {
            datagram_size: None,
            max_au_bytes: DEFAULT_MAX_AU_BYTES,
            lenient: false,
        }
    }
}

/// One complete, Annex-B coded picture (all its slices), ready to feed to a decoder as one packet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessUnit<T = Instant> {
    /// Annex-B bytes with start codes; IDR units begin with the latest SPS and PPS.
    pub data: Vec<u8>,
    /// Whether this is an IDR picture (decodable on its own).
    pub is_idr: bool,
    /// Arrival time of the first datagram that contributed bytes to this unit.
    pub first_arrival: T,
    /// Arrival time of the datagram that carried this unit's last byte.
    pub last_arrival: T,
    /// Sequence number among all access units the reassembler completed, dropped ones included,
    /// so a gap in `index` means frames were lost.
    pub index: u64,
}

/// Counters of a [`Reassembler`]; cheap to copy and serialise.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReassemblyStats {
    /// Datagrams pushed.
    pub datagrams: u64,
    /// Payload bytes pushed.
    pub bytes: u64,
    /// Access units emitted.
    pub frames: u64,
    /// IDR access units emitted.
    pub idr_frames: u64,
    /// Access units dropped while waiting for an IDR (start-up or after a resync).
    pub dropped_before_idr: u64,
    /// Corruption events detected (missing first or last datagram, oversized unit, ...).
    pub corrupt: u64,
    /// Transitions into the "wait for the next IDR" state.
    pub resyncs: u64,
}

/// Classification of a NAL unit from its first payload bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct NalClass {
    kind: u8,
    /// For slices: `first_mb_in_slice == 0`.
    first_mb_zero: bool,
}

impl NalClass {
    fn is_slice(self) -> bool {
        matches!(
            self.kind,
            nal_type::SLICE | nal_type::PARTITION_A | nal_type::IDR
        )
    }

    /// Whether a NAL of this class, following a slice, begins a new access unit (H.264 7.4.1.2.3).
    fn starts_access_unit(self) -> bool {
        match self.kind {
            nal_type::SEI | nal_type::SPS | nal_type::PPS | nal_type::AUD | 14..=18 => true,
            _ => self.is_slice() && self.first_mb_zero,
        }
    }
}

/// Classify a NAL from its payload (header byte first); `None` until enough bytes are there.
fn classify(payload: &[u8]) -> Option<NalClass> {
    let header = *payload.first()?;
    let kind = header & 0x1f;
    let is_slice = matches!(
        kind,
        nal_type::SLICE | nal_type::PARTITION_A | nal_type::IDR
    );
    if !is_slice {
        return Some(NalClass {
            kind,
            first_mb_zero: false,
        });
    }
    // first_mb_in_slice is ue(v); its value is 0 iff its first bit is 1.
    let first = *payload.get(1)?;
    Some(NalClass {
        kind,
        first_mb_zero: first & 0x80 != 0,
    })
}

/// Reassembles Tello video datagrams into access units. See the module documentation.
#[derive(Debug, Clone)]
pub struct Reassembler<T = Instant> {
    cfg: ReassemblerConfig,
    stats: ReassemblyStats,
    // --- byte scanner ---
    /// Length of the run of zero bytes just scanned (start code detection).
    zeros: usize,
    /// Bytes of the NAL being received, start code included; meaningful if `nal_open`.
    nal: Vec<u8>,
    nal_open: bool,
    /// The current NAL's bytes are being thrown away (oversized unit).
    nal_discard: bool,
    nal_class: Option<NalClass>,
    nal_start_sc_len: usize,
    nal_first: Option<T>,
    nal_last: Option<T>,
    /// A datagram of full size was the last one: the next datagram continues the chunk.
    chunk_open: bool,
    // --- access unit under construction ---
    au: Vec<u8>,
    au_has_slice: bool,
    au_is_idr: bool,
    au_first_mb_zero: bool,
    au_corrupt: bool,
    au_aud_end: usize,
    au_first: Option<T>,
    au_last: Option<T>,
    // --- stream state ---
    sps: Option<Vec<u8>>,
    pps: Option<Vec<u8>>,
    params_pending: bool,
    synced: bool,
    next_index: u64,
}

impl<T: Copy> Default for Reassembler<T> {
    fn default() -> Self {
        Self::new(ReassemblerConfig::default())
    }
}

impl<T: Copy> Reassembler<T> {
    /// A reassembler waiting for its first IDR.
    #[must_use]
    pub fn new(cfg: ReassemblerConfig) -> Self {
        Self {
            cfg,
            stats: ReassemblyStats::default(),
            zeros: 0,
            nal: Vec::with_capacity(64 * 1024),
            nal_open: false,
            nal_discard: false,
            nal_class: None,
            nal_start_sc_len: 0,
            nal_first: None,
            nal_last: None,
            chunk_open: false,
            au: Vec::with_capacity(64 * 1024),
            au_has_slice: false,
            au_is_idr: false,
            au_first_mb_zero: false,
            au_corrupt: false,
            au_aud_end: 0,
            au_first: None,
            au_last: None,
            sps: None,
            pps: None,
            params_pending: false,
            synced: false,
            next_index: 0,
        }
    }

    /// The configuration in use.
    #[must_use]
    pub fn config(&self) -> ReassemblerConfig {
        self.cfg
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> ReassemblyStats {
        self.stats
    }

    /// Whether the reassembler is emitting frames (false while waiting for an IDR).
    #[must_use]
    pub fn is_synced(&self) -> bool {
        self.synced
    }

    /// Latest SPS and PPS seen (with start codes), if any.
    #[must_use]
    pub fn parameter_sets(&self) -> (Option<&[u8]>, Option<&[u8]>) {
        (self.sps.as_deref(), self.pps.as_deref())
    }

    /// Drop everything until the next IDR (call after a decode error). The unit being assembled
    /// is kept and emitted only if it turns out to be an IDR.
    pub fn resync(&mut self) {
        if self.synced {
            self.synced = false;
            self.stats.resyncs += 1;
        }
    }

    /// Feed one datagram that arrived at `now`; completed access units are appended to `out`.
    pub fn push(&mut self, now: T, datagram: &[u8], out: &mut Vec<AccessUnit<T>>) {
        self.stats.datagrams += 1;
        self.stats.bytes += datagram.len() as u64;

        if let Some(size) = self.cfg.datagram_size {
            if !self.chunk_open && !begins_with_start_code(datagram) {
                // The first datagram of this chunk was lost or reordered: its NALs are headless.
                if !datagram.is_empty() {
                    self.corruption();
                }
                self.abandon_nal();
            }
            self.scan(now, datagram, out);
            if datagram.len() < size {
                self.end_chunk(out);
            } else {
                self.chunk_open = true;
            }
        } else {
            self.scan(now, datagram, out);
        }
    }

    /// End of input: finish the NAL and access unit in progress and emit it if complete.
    pub fn flush(&mut self, out: &mut Vec<AccessUnit<T>>) {
        self.end_chunk(out);
    }

    fn end_chunk(&mut self, out: &mut Vec<AccessUnit<T>>) {
        self.finish_nal();
        self.finish_au(out);
        self.zeros = 0;
        self.chunk_open = false;
    }

    /// Damage that costs frames: counted (only while synced, so joining mid-stream is not
    /// corruption) and followed by a resync.
    fn corruption(&mut self) {
        if self.synced {
            self.stats.corrupt += 1;
            if !self.cfg.lenient {
                self.resync();
            }
        }
    }

    /// Forget the NAL in progress (its bytes are garbage) until the next start code.
    fn abandon_nal(&mut self) {
        self.nal.clear();
        self.nal_open = false;
        self.nal_discard = false;
        self.nal_class = None;
        self.zeros = 0;
    }

    fn scan(&mut self, now: T, data: &[u8], out: &mut Vec<AccessUnit<T>>) {
        let mut i = 0;
        while i < data.len() {
            // Fast path: copy bytes of an already classified NAL up to the next possible start
            // code (a 0x01 byte).
            if self.nal_open && (self.nal_class.is_some() || self.nal_discard) {
                let rest = &data[i..];
                let stop = rest.iter().position(|&b| b == 1).unwrap_or(rest.len());
                if stop > 0 {
                    let chunk = &rest[..stop];
                    let trailing = chunk.iter().rev().take_while(|&&b| b == 0).count();
                    self.zeros = if trailing == chunk.len() {
                        self.zeros + trailing
                    } else {
                        trailing
                    };
                    self.append_nal(now, chunk, trailing != chunk.len());
                    if self.overflowed() {
                        self.on_overflow();
                    }
                    i += stop;
                    continue;
                }
            }
            let b = data[i];
            if b == 1 && self.zeros >= 2 {
                let sc_len = if self.zeros >= 3 { 4 } else { 3 };
                // The start code's zeros were already appended to the previous NAL: take them
                // back.
                if self.nal_open && !self.nal_discard {
                    let keep = self.nal.len().saturating_sub(sc_len - 1);
                    self.nal.truncate(keep);
                }
                self.finish_nal();
                self.nal_open = true;
                self.nal_discard = false;
                self.nal_class = None;
                self.nal_start_sc_len = sc_len;
                self.nal_first = Some(now);
                self.nal_last = Some(now);
                self.nal.clear();
                self.nal.extend_from_slice(&[0, 0, 0, 1][4 - sc_len..]);
                self.zeros = 0;
                i += 1;
                continue;
            }
            self.zeros = if b == 0 { self.zeros + 1 } else { 0 };
            if self.nal_open {
                self.append_nal(now, &[b], b != 0);
                if self.nal_class.is_none() && !self.nal_discard {
                    if let Some(class) = classify(&self.nal[self.nal_start_sc_len..]) {
                        self.nal_class = Some(class);
                        self.on_nal_classified(class, out);
                    }
                }
                if self.overflowed() {
                    self.on_overflow();
                }
            }
            i += 1;
        }
    }

    /// `nonzero`: `bytes` holds a non-zero byte. Zero bytes may turn out to be the next start
    /// code, so they do not move the NAL's last arrival time.
    fn append_nal(&mut self, now: T, bytes: &[u8], nonzero: bool) {
        if !self.nal_discard {
            self.nal.extend_from_slice(bytes);
        }
        if nonzero {
            self.nal_last = Some(now);
        }
    }

    fn overflowed(&self) -> bool {
        !self.nal_discard && self.au.len() + self.nal.len() > self.cfg.max_au_bytes
    }

    fn on_overflow(&mut self) {
        self.au_corrupt = true;
        self.au.clear();
        self.nal.clear();
        self.nal_discard = true;
    }

    /// A new NAL has been classified: if it begins a new access unit, the current one is done.
    fn on_nal_classified(&mut self, class: NalClass, out: &mut Vec<AccessUnit<T>>) {
        if self.au_has_slice && class.starts_access_unit() {
            self.finish_au(out);
        }
    }

    /// The NAL in progress is complete: store a parameter set or append to the access unit.
    fn finish_nal(&mut self) {
        if !self.nal_open {
            return;
        }
        self.nal_open = false;
        let class = self.nal_class.take();
        let discard = std::mem::replace(&mut self.nal_discard, false);
        let (Some(class), false) = (class, discard) else {
            // Truncated before its header could be read, or part of an oversized unit.
            self.nal.clear();
            return;
        };
        if self.au_first.is_none() {
            self.au_first = self.nal_first;
        }
        if self.nal_last.is_some() {
            self.au_last = self.nal_last;
        }
        match class.kind {
            nal_type::SPS => {
                self.sps = Some(std::mem::take(&mut self.nal));
                self.params_pending = true;
            }
            nal_type::PPS => {
                self.pps = Some(std::mem::take(&mut self.nal));
                self.params_pending = true;
            }
            _ => {
                if class.is_slice() {
                    if !self.au_has_slice {
                        self.au_first_mb_zero = class.first_mb_zero;
                    }
                    self.au_has_slice = true;
                    self.au_is_idr |= class.kind == nal_type::IDR;
                }
                self.au.extend_from_slice(&self.nal);
                if class.kind == nal_type::AUD && self.au.len() == self.nal.len() {
                    self.au_aud_end = self.au.len();
                }
                self.nal.clear();
            }
        }
    }

    /// Emit, drop or keep (no slice yet) the access unit under construction.
    fn finish_au(&mut self, out: &mut Vec<AccessUnit<T>>) {
        if self.au_corrupt {
            self.corruption();
            if self.au_has_slice {
                self.next_index += 1;
            }
            self.reset_au();
            return;
        }
        if !self.au_has_slice {
            return;
        }
        let index = self.next_index;
        self.next_index += 1;
        if !self.au_first_mb_zero {
            // Its first slice was lost.
            self.corruption();
            self.reset_au();
            return;
        }
        if !self.synced {
            if self.au_is_idr && self.sps.is_some() && self.pps.is_some() {
                self.synced = true;
            } else {
                self.stats.dropped_before_idr += 1;
                self.reset_au();
                return;
            }
        }
        let (Some(first), Some(last)) = (self.au_first, self.au_last) else {
            self.reset_au();
            return;
        };
        let mut data = Vec::with_capacity(self.au.len() + 64);
        data.extend_from_slice(&self.au[..self.au_aud_end]);
        if self.au_is_idr || self.params_pending {
            if let Some(sps) = &self.sps {
                data.extend_from_slice(sps);
            }
            if let Some(pps) = &self.pps {
                data.extend_from_slice(pps);
            }
            self.params_pending = false;
        }
        data.extend_from_slice(&self.au[self.au_aud_end..]);
        self.stats.frames += 1;
        if self.au_is_idr {
            self.stats.idr_frames += 1;
        }
        out.push(AccessUnit {
            data,
            is_idr: self.au_is_idr,
            first_arrival: first,
            last_arrival: last,
            index,
        });
        self.reset_au();
    }

    fn reset_au(&mut self) {
        self.au.clear();
        self.au_has_slice = false;
        self.au_is_idr = false;
        self.au_first_mb_zero = false;
        self.au_corrupt = false;
        self.au_aud_end = 0;
        self.au_first = None;
        self.au_last = None;
    }
}

/// What an Annex-B stream carries, to tell a user why nothing in it decodes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct StreamContents {
    /// NAL units found.
    pub nal_units: usize,
    /// Sequence parameter sets (type 7).
    pub sps: usize,
    /// Picture parameter sets (type 8).
    pub pps: usize,
    /// IDR slices (type 5): keyframes.
    pub idr: usize,
    /// Non-IDR slices (type 1).
    pub slices: usize,
}

impl StreamContents {
    /// Counts the NAL units of each buffer.
    pub fn of<'a>(buffers: impl IntoIterator<Item = &'a [u8]>) -> Self {
        let mut c = StreamContents::default();
        for b in buffers {
            for n in nal_units(b) {
                c.nal_units += 1;
                match n.kind() {
                    1 => c.slices += 1,
                    5 => c.idr += 1,
                    7 => c.sps += 1,
                    8 => c.pps += 1,
                    _ => {}
                }
            }
        }
        c
    }

    /// Why a decoder gets no picture out of such a stream, in words.
    #[must_use]
    pub fn why_undecodable(&self) -> String {
        if self.nal_units == 0 {
            "not an H.264 stream (no Annex-B start codes)".into()
        } else if self.sps == 0 || self.pps == 0 {
            format!(
                "H.264 without parameter sets (no SPS/PPS; {} slices, {} of them keyframes): a \
                 fragment cut from inside a stream; keep the part from a keyframe that carries \
                 SPS and PPS",
                self.slices + self.idr,
                self.idr
            )
        } else if self.idr == 0 {
            format!(
                "H.264 with parameter sets but no keyframe (IDR; {} predicted slices only): \
                 nothing to start decoding from",
                self.slices
            )
        } else {
            format!(
                "H.264 with SPS, PPS and {} keyframes that the decoder rejected (damaged or \
                 an unsupported profile)",
                self.idr
            )
        }
    }
}

/// Whether `data` starts with a 3- or 4-byte Annex-B start code.
#[must_use]
pub fn begins_with_start_code(data: &[u8]) -> bool {
    data.starts_with(&[0, 0, 1]) || data.starts_with(&[0, 0, 0, 1])
}

/// One NAL unit inside an Annex-B buffer, as found by [`nal_units`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NalRef<'a> {
    /// The NAL with its start code (trailing zero bytes before the next start code included).
    pub with_start_code: &'a [u8],
    /// The NAL without its start code (header byte first).
    pub payload: &'a [u8],
}

impl NalRef<'_> {
    /// `nal_unit_type` (0 if the NAL is empty).
    #[must_use]
    pub fn kind(&self) -> u8 {
        self.payload.first().map_or(0, |h| h & 0x1f)
    }
}

/// Iterator over the NAL units of an Annex-B buffer; bytes before the first start code are
/// skipped. A 4-byte start code's leading zero belongs to the NAL that follows it.
pub fn nal_units(data: &[u8]) -> impl Iterator<Item = NalRef<'_>> {
    let mut pos = find_start_code(data, 0);
    std::iter::from_fn(move || {
        let (start, sc_len) = pos?;
        let payload_start = start + sc_len;
        let next = find_start_code(data, payload_start);
        let end = next.map_or(data.len(), |(s, _)| s);
        pos = next;
        Some(NalRef {
            with_start_code: data.get(start..end)?,
            payload: data.get(payload_start..end)?,
        })
    })
}

/// The next start code at or after `from`: (position, length 3 or 4).
fn find_start_code(data: &[u8], from: usize) -> Option<(usize, usize)> {
    let mut i = from;
    while i + 3 <= data.len() {
        if data[i + 2] > 1 {
            i += 3;
        } else if data[i] == 0 && data[i + 1] == 0 && data[i + 2] == 1 {
            if i > from && data[i - 1] == 0 {
                return Some((i - 1, 4));
            }
            return Some((i, 3));
        } else {
            i += 1;
        }
    }
    None
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Synthetic NAL builder: correct header bytes and first_mb bit, payload free of start-code
    /// emulation (no zero bytes).
    pub(crate) fn nal(header: u8, first_mb_zero: Option<bool>, len: usize, seed: u64) -> Vec<u8> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v = vec![0, 0, 0, 1, header];
        if let Some(z) = first_mb_zero {
            // ue(0) = "1", ue(1) = "010"
            v.push(if z { 0x88 } else { 0x48 });
        }
        while v.len() < len {
            v.push(rng.gen_range(1..=255));
        }
        v.truncate(len.max(6));
        v
    }

    pub(crate) const SPS: [u8; 13] = [
        0, 0, 0, 1, 0x67, 0x4d, 0x40, 0x28, 0x95, 0xa0, 0x3c, 0x05, 0xb9,
    ];
    pub(crate) const PPS: [u8; 8] = [0, 0, 0, 1, 0x68, 0xee, 0x38, 0x80];

    /// A synthetic stream: `frames[i]` is the full access unit (IDR ones include SPS+PPS).
    pub(crate) fn synthetic_stream(
        n: usize,
        gop: usize,
        slices: usize,
        sizes: &dyn Fn(usize) -> usize,
    ) -> Vec<Vec<u8>> {
        (0..n)
            .map(|i| {
                let idr = i % gop == 0;
                let mut au = Vec::new();
                if idr {
                    au.extend_from_slice(&SPS);
                    au.extend_from_slice(&PPS);
                }
                let total = sizes(i);
                let per = (total / slices).max(8);
                for s in 0..slices {
                    let header = if idr { 0x65 } else { 0x41 };
                    let len = if s + 1 == slices {
                        total.saturating_sub(per * (slices - 1)).max(8)
                    } else {
                        per
                    };
                    au.extend(nal(header, Some(s == 0), len, (i * 31 + s) as u64));
                }
                au
            })
            .collect()
    }

    /// Tello-style packetization (parameter sets alone, then frame cut at `mtu`).
    pub(crate) fn packets(au: &[u8], mtu: usize) -> Vec<Vec<u8>> {
        crate::video::encode::packetize(au, mtu)
            .map(<[u8]>::to_vec)
            .collect()
    }

    fn run(
        r: &mut Reassembler<u64>,
        datagrams: &[(u64, Vec<u8>)],
    ) -> Vec<(usize, AccessUnit<u64>)> {
        let mut out = Vec::new();
        let mut all = Vec::new();
        for (k, (t, d)) in datagrams.iter().enumerate() {
            r.push(*t, d, &mut out);
            all.extend(out.drain(..).map(|au| (k, au)));
        }
        r.flush(&mut out);
        all.extend(out.drain(..).map(|au| (datagrams.len(), au)));
        all
    }

    /// Datagrams of `frames`, tagged with (frame index, datagram index within frame).
    fn tello_datagrams(frames: &[Vec<u8>], mtu: usize) -> Vec<(usize, Vec<u8>)> {
        frames
            .iter()
            .enumerate()
            .flat_map(|(i, f)| packets(f, mtu).into_iter().map(move |d| (i, d)))
            .collect()
    }

    fn check_clean(frames: &[Vec<u8>], mtu: usize) {
        let dg = tello_datagrams(frames, mtu);
        let last_of: Vec<usize> = (0..frames.len())
            .map(|f| dg.iter().rposition(|(i, _)| *i == f).unwrap())
            .collect();
        let input: Vec<(u64, Vec<u8>)> = dg
            .iter()
            .enumerate()
            .map(|(k, (_, d))| (k as u64, d.clone()))
            .collect();
        let mut r = Reassembler::new(ReassemblerConfig {
            datagram_size: Some(mtu),
            ..Default::default()
        });
        let got = run(&mut r, &input);
        assert_eq!(got.len(), frames.len(), "frame count");
        for (f, (k, au)) in got.iter().enumerate() {
            assert_eq!(au.data, frames[f], "frame {f} bit-identical");
            assert_eq!(au.index, f as u64);
            assert_eq!(au.is_idr, frames[f][4] == 0x67);
            let exact = (frames[f].len() - if au.is_idr { 21 } else { 0 }).is_multiple_of(mtu);
            if exact {
                assert_eq!(
                    *k,
                    last_of[f] + 1,
                    "exact multiple: emitted on next datagram"
                );
            } else if !exact {
                assert_eq!(*k, last_of[f], "zero delay for frame {f}");
            }
            assert_eq!(au.last_arrival, last_of[f] as u64);
        }
        let s = r.stats();
        assert_eq!(s.corrupt, 0);
        assert_eq!(s.dropped_before_idr, 0);
    }

    #[test]
    fn nal_units_splits_3_and_4_byte_start_codes() {
        let data = [
            9, 0, 0, 1, 0x67, 1, 2, 0, 0, 0, 1, 0x68, 3, 0, 0, 1, 0x65, 0x88,
        ];
        let nals: Vec<_> = nal_units(&data).collect();
        assert_eq!(nals.len(), 3);
        assert_eq!(nals[0].with_start_code, &[0, 0, 1, 0x67, 1, 2]);
        assert_eq!(nals[1].with_start_code, &[0, 0, 0, 1, 0x68, 3]);
        assert_eq!(nals[2].payload, &[0x65, 0x88]);
        assert_eq!(nals[2].kind(), 5);
        assert_eq!(nal_units(&[1, 2, 3]).count(), 0);
    }

    #[test]
    fn single_slice_stream_cut_at_1460() {
        let frames = synthetic_stream(95, 30, 1, &|i| 3000 + (i * 977) % 9000);
        check_clean(&frames, TELLO_DATAGRAM_SIZE);
    }

    #[test]
    fn multi_slice_frames_stay_one_unit() {
        let frames = synthetic_stream(40, 10, 4, &|i| 4000 + (i * 577) % 8000);
        check_clean(&frames, TELLO_DATAGRAM_SIZE);
    }

    #[test]
    fn exact_multiple_frames_are_not_merged() {
        // Every frame's slices total an exact multiple of 1460 bytes.
        let frames = synthetic_stream(20, 5, 1, &|i| 1460 * (1 + i % 4));
        check_clean(&frames, TELLO_DATAGRAM_SIZE);
        let frames = synthetic_stream(20, 5, 2, &|i| 1460 * (2 + i % 3));
        check_clean(&frames, TELLO_DATAGRAM_SIZE);
    }

    #[test]
    fn parameter_sets_alone_are_not_frames() {
        let mut r = Reassembler::<u64>::default();
        let mut out = Vec::new();
        r.push(0, &SPS, &mut out);
        r.push(1, &PPS, &mut out);
        assert!(out.is_empty());
        assert_eq!(r.parameter_sets(), (Some(&SPS[..]), Some(&PPS[..])));
        r.push(2, &nal(0x65, Some(true), 500, 1), &mut out);
        assert_eq!(out.len(), 1);
        assert!(out[0].is_idr);
        assert!(out[0].data.starts_with(&SPS));
        assert_eq!(out[0].first_arrival, 0);
        assert_eq!(out[0].last_arrival, 2);
    }

    #[test]
    fn idr_gets_latest_parameter_sets_even_if_they_came_earlier() {
        let mut r = Reassembler::<u64>::default();
        let mut out = Vec::new();
        r.push(0, &SPS, &mut out);
        r.push(0, &PPS, &mut out);
        r.push(1, &nal(0x65, Some(true), 500, 1), &mut out);
        r.push(2, &nal(0x41, Some(true), 500, 2), &mut out);
        // An IDR without parameter sets in front of it.
        r.push(3, &nal(0x65, Some(true), 500, 3), &mut out);
        assert_eq!(out.len(), 3);
        assert!(!out[1].data.starts_with(&SPS));
        let mut expect = SPS.to_vec();
        expect.extend_from_slice(&PPS);
        expect.extend(nal(0x65, Some(true), 500, 3));
        assert_eq!(out[2].data, expect);
    }

    #[test]
    fn aud_stays_first() {
        let aud = [0, 0, 0, 1, 0x09, 0xf0];
        let mut r = Reassembler::<u64>::new(ReassemblerConfig::byte_stream());
        let mut stream = aud.to_vec();
        stream.extend_from_slice(&SPS);
        stream.extend_from_slice(&PPS);
        stream.extend(nal(0x65, Some(true), 300, 1));
        let mut out = Vec::new();
        r.push(0, &stream, &mut out);
        r.flush(&mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].data, stream);
    }

    #[test]
    fn joining_mid_stream_drops_until_idr() {
        let frames = synthetic_stream(70, 30, 1, &|i| 2000 + i * 100);
        let dg = tello_datagrams(&frames, 1460);
        // Join in the middle of frame 12.
        let start = dg.iter().position(|(i, _)| *i == 12).unwrap() + 1;
        let input: Vec<(u64, Vec<u8>)> = dg[start..]
            .iter()
            .map(|(i, d)| (*i as u64, d.clone()))
            .collect();
        let mut r = Reassembler::default();
        let got = run(&mut r, &input);
        let firsts: Vec<u64> = got.iter().map(|(_, a)| a.last_arrival).collect();
        assert_eq!(firsts, (30..70).collect::<Vec<u64>>());
        for (_, au) in &got {
            assert_eq!(au.data, frames[au.last_arrival as usize]);
        }
        let s = r.stats();
        assert_eq!(s.dropped_before_idr, 30 - 13);
        assert_eq!(s.corrupt, 0, "joining is not corruption");
    }

    /// Datagrams tagged with their frame index.
    type Tagged = Vec<(usize, Vec<u8>)>;

    /// Loss/reorder model test: frames that are intact and whose GOP has been intact since its
    /// IDR are produced exactly once and bit-identical; nothing merged.
    fn check_damaged(frames: &[Vec<u8>], gop: usize, damage: &dyn Fn(&mut Tagged)) {
        let clean = tello_datagrams(frames, 1460);
        let mut dg = clean.clone();
        damage(&mut dg);
        // Frame f is "intact" if its datagrams appear contiguous and complete in order.
        let intact = |f: usize| {
            let want: Vec<&Vec<u8>> = clean
                .iter()
                .filter(|(i, _)| *i == f)
                .map(|(_, d)| d)
                .collect();
            let pos: Vec<usize> = dg
                .iter()
                .enumerate()
                .filter(|(_, (i, _))| *i == f)
                .map(|(k, _)| k)
                .collect();
            pos.len() == want.len()
                && pos.windows(2).all(|w| w[1] == w[0] + 1)
                && pos.iter().zip(&want).all(|(k, d)| &&dg[*k].1 == d)
        };
        let input: Vec<(u64, Vec<u8>)> = dg.iter().map(|(i, d)| (*i as u64, d.clone())).collect();
        let mut r = Reassembler::default();
        let got = run(&mut r, &input);
        // Everything emitted is either an original frame or a damaged copy of one (never two).
        let mut seen = std::collections::HashSet::new();
        for (_, au) in &got {
            if let Some(f) = frames.iter().position(|f| *f == au.data) {
                assert!(seen.insert(f), "frame {f} emitted twice");
            } else {
                let nslices = nal_units(&au.data)
                    .filter(|n| n.kind() == 1 || n.kind() == 5)
                    .filter(|n| n.payload.get(1).is_some_and(|b| b & 0x80 != 0))
                    .count();
                assert!(nslices <= 1, "merged frames");
            }
        }
        for g in (0..frames.len()).step_by(gop) {
            for f in g..(g + gop).min(frames.len()) {
                if !intact(f) {
                    break;
                }
                if !(g..f).all(intact) {
                    break;
                }
                assert!(seen.contains(&f), "intact frame {f} not produced");
            }
        }
    }

    #[test]
    fn lost_first_datagram_is_detected() {
        let frames = synthetic_stream(60, 20, 1, &|i| 5000 + i * 50);
        check_damaged(&frames, 20, &|dg| {
            let k = dg.iter().position(|(i, _)| *i == 5).unwrap();
            dg.remove(k);
        });
        let mut r = Reassembler::<u64>::default();
        let mut out = Vec::new();
        let dg = tello_datagrams(&frames, 1460);
        let skip = dg.iter().position(|(i, _)| *i == 5).unwrap();
        for (k, d) in dg.iter().enumerate() {
            if k != skip {
                r.push(k as u64, &d.1, &mut out);
            }
        }
        assert_eq!(r.stats().corrupt, 1);
        assert_eq!(r.stats().resyncs, 1);
        assert_eq!(out.len(), 5 + 40);
    }

    #[test]
    fn lost_last_datagram_costs_only_that_frame() {
        let frames = synthetic_stream(60, 20, 1, &|i| 5000 + i * 50);
        check_damaged(&frames, 20, &|dg| {
            let k = dg.iter().rposition(|(i, _)| *i == 25).unwrap();
            dg.remove(k);
        });
    }

    #[test]
    fn reordered_datagrams() {
        let frames = synthetic_stream(60, 20, 2, &|i| 5000 + i * 50);
        check_damaged(&frames, 20, &|dg| {
            let k = dg.iter().position(|(i, _)| *i == 7).unwrap();
            dg.swap(k, k + 1);
            let k = dg.iter().rposition(|(i, _)| *i == 33).unwrap();
            dg.swap(k, k - 1);
            let k = dg.iter().rposition(|(i, _)| *i == 47).unwrap();
            dg.swap(k, k + 1);
        });
    }

    #[test]
    fn lenient_mode_drops_only_the_damaged_unit() {
        // 30 frames, IDR every 10, 3000 bytes each (3 datagrams of 1460).
        let frames = synthetic_stream(30, 10, 1, &|_| 3000);
        let dg = tello_datagrams(&frames, 1460);
        // Lose the first datagram of frame 3 and the second one of frame 5.
        let first3 = dg.iter().position(|(i, _)| *i == 3).unwrap();
        let second5 = dg.iter().position(|(i, _)| *i == 5).unwrap() + 1;
        let input: Vec<(u64, Vec<u8>)> = dg
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != first3 && *k != second5)
            .map(|(k, (_, d))| (k as u64, d.clone()))
            .collect();
        let frame_of = |au: &AccessUnit<u64>| {
            frames
                .iter()
                .position(|f| {
                    let key = &f[f.len() - 2990..f.len() - 2950];
                    au.data.windows(key.len()).any(|w| w == key)
                })
                .unwrap()
        };
        let strict = run(&mut Reassembler::new(ReassemblerConfig::default()), &input);
        let mut lenient = Reassembler::new(ReassemblerConfig {
            lenient: true,
            ..Default::default()
        });
        let got = run(&mut lenient, &input);
        let strict: Vec<usize> = strict.iter().map(|(_, au)| frame_of(au)).collect();
        let got: Vec<usize> = got.iter().map(|(_, au)| frame_of(au)).collect();
        // Strict: frames 3..9 are gone (waiting for the IDR at 10).
        assert_eq!(
            strict,
            [0, 1, 2].into_iter().chain(10..30).collect::<Vec<_>>()
        );
        // Lenient: only frame 3 is gone; frame 5 comes out short (the decoder conceals it).
        assert_eq!(got, (0..30).filter(|&i| i != 3).collect::<Vec<_>>());
        assert_eq!(lenient.stats().corrupt, 1);
    }

    #[test]
    fn oversized_unit_is_dropped() {
        let mut r = Reassembler::<u64>::new(ReassemblerConfig {
            max_au_bytes: 10_000,
            ..Default::default()
        });
        let mut out = Vec::new();
        let mut frames = synthetic_stream(10, 5, 1, &|_| 3000);
        frames[2] = synthetic_stream(1, 5, 1, &|_| 20_000)[0].clone();
        frames[2][4] = 0x41;
        for f in &frames {
            for d in packets(f, 1460) {
                r.push(0, &d, &mut out);
            }
        }
        assert_eq!(out.len(), 2 + 5);
        assert_eq!(r.stats().corrupt, 1);
    }

    #[test]
    fn resync_drops_until_next_idr() {
        let frames = synthetic_stream(40, 10, 1, &|_| 2500);
        let mut r = Reassembler::<u64>::default();
        let mut out = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            if i == 13 {
                r.resync();
            }
            for d in packets(f, 1460) {
                r.push(i as u64, &d, &mut out);
            }
        }
        let idx: Vec<u64> = out.iter().map(|a| a.last_arrival).collect();
        let expect: Vec<u64> = (0..13).chain(20..40).collect();
        assert_eq!(idx, expect);
        assert_eq!(r.stats().resyncs, 1);
        assert_eq!(r.stats().dropped_before_idr, 7);
    }

    #[test]
    fn byte_stream_mode_emits_on_next_unit_and_flush() {
        let frames = synthetic_stream(12, 6, 3, &|i| 1000 + i * 300);
        let all: Vec<u8> = frames.concat();
        let mut r = Reassembler::<u64>::new(ReassemblerConfig::byte_stream());
        let mut out = Vec::new();
        r.push(0, &all, &mut out);
        assert_eq!(out.len(), 11);
        r.flush(&mut out);
        let got: Vec<Vec<u8>> = out.into_iter().map(|a| a.data).collect();
        assert_eq!(got, frames);
    }

    proptest! {
        #[test]
        fn random_cut_sizes_tello_mode(mtu in 20usize..3000, seed in 0u64..1000, slices in 1usize..4) {
            let frames = synthetic_stream(25, 8, slices, &|i| 200 + ((i as u64 * 7919 + seed * 13) % 6000) as usize);
            check_clean(&frames, mtu);
        }

        #[test]
        fn random_datagram_sizes_byte_stream(cuts in proptest::collection::vec(1usize..700, 1..200), slices in 1usize..4) {
            let frames = synthetic_stream(20, 7, slices, &|i| 100 + (i * 389) % 3000);
            let all = frames.concat();
            let mut r = Reassembler::<u64>::new(ReassemblerConfig::byte_stream());
            let mut out = Vec::new();
            let mut pos = 0;
            let mut k = 0;
            while pos < all.len() {
                let n = cuts[k % cuts.len()].min(all.len() - pos);
                r.push(k as u64, &all[pos..pos + n], &mut out);
                pos += n;
                k += 1;
            }
            r.flush(&mut out);
            let got: Vec<Vec<u8>> = out.into_iter().map(|a| a.data).collect();
            prop_assert_eq!(got, frames);
        }

        #[test]
        fn never_panics_on_arbitrary_bytes(
            dgs in proptest::collection::vec(proptest::collection::vec(prop_oneof![Just(0u8), Just(1u8), any::<u8>()], 0..1600), 0..40),
            framed in any::<bool>(),
        ) {
            let cfg = if framed {
                ReassemblerConfig { datagram_size: Some(64), max_au_bytes: 4000, lenient: false }
            } else {
                ReassemblerConfig { datagram_size: None, max_au_bytes: 4000, lenient: false }
            };
            let mut r = Reassembler::<u64>::new(cfg);
            let mut out = Vec::new();
            for (k, d) in dgs.iter().enumerate() {
                if k % 7 == 3 { r.resync(); }
                r.push(k as u64, d, &mut out);
            }
            r.flush(&mut out);
            for au in &out {
                prop_assert!(au.data.len() <= 4000 + 64 * 1024);
                prop_assert!(begins_with_start_code(&au.data));
            }
            prop_assert_eq!(r.stats().frames as usize, out.len());
        }

        #[test]
        fn random_loss_and_reorder(seed in 0u64..10_000) {
            let frames = synthetic_stream(45, 15, 2, &|i| 1500 + (i * 1237) % 9000);
            check_damaged(&frames, 15, &|dg| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                for _ in 0..3 {
                    let k = rng.gen_range(0..dg.len());
                    if rng.gen_bool(0.5) { dg.remove(k); } else if k + 1 < dg.len() { dg.swap(k, k + 1); }
                }
            });
        }
    }

    #[test]
    fn stream_contents_say_what_is_missing() {
        let nal = |t: u8| vec![0u8, 0, 0, 1, t, 0x88, 0x84];
        let cat = |ts: &[u8]| ts.iter().flat_map(|&t| nal(t)).collect::<Vec<u8>>();
        let why = |b: &[u8]| StreamContents::of([b]).why_undecodable();
        assert!(why(b"junk without start codes").starts_with("not an H.264 stream"));
        let p_only = cat(&[0x41, 0x41, 0x41]);
        assert_eq!(
            StreamContents::of([p_only.as_slice()]),
            StreamContents {
                nal_units: 3,
                slices: 3,
                ..StreamContents::default()
            }
        );
        assert!(why(&p_only).starts_with("H.264 without parameter sets"));
        assert!(why(&cat(&[0x67, 0x68, 0x41])).contains("no keyframe"));
        assert!(why(&cat(&[0x67, 0x68, 0x65])).contains("1 keyframes that the decoder rejected"));
    }
}
