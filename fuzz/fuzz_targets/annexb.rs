//! The Annex-B reassembler on arbitrary datagram sequences (strict, lenient and byte-stream
//! modes): never panics, never emits an empty unit, indices strictly increase.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tello_yaw::video::annexb::{Reassembler, ReassemblerConfig};

fuzz_target!(|data: &[u8]| {
    let configs = [
        ReassemblerConfig::default(),
        ReassemblerConfig {
            lenient: true,
            ..ReassemblerConfig::default()
        },
        ReassemblerConfig {
            datagram_size: Some(64),
            max_au_bytes: 4096,
            lenient: false,
        },
        ReassemblerConfig::byte_stream(),
    ];
    for cfg in configs {
        let mut r = Reassembler::new(cfg);
        let mut out = Vec::new();
        // Cut the input into datagrams: each starts with a length byte (x 8, capped at 1460).
        let mut rest = data;
        let mut t = 0u64;
        while let Some((&n, tail)) = rest.split_first() {
            let len = (usize::from(n) * 8).min(1460).min(tail.len());
            let (dg, tail) = tail.split_at(len);
            r.push(t, dg, &mut out);
            t += 1;
            rest = tail;
        }
        r.flush(&mut out);
        let mut last = None;
        for au in &out {
            assert!(!au.data.is_empty());
            assert!(last.is_none_or(|l| au.index > l), "indices increase");
            last = Some(au.index);
        }
    }
});
