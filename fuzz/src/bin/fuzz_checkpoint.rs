//! AFL++ harness: [`amcbf_fuzz::checkpoint`] on every input (`cargo xtask fuzz --only checkpoint`).

fn main() {
    afl::fuzz!(|data: &[u8]| amcbf_fuzz::checkpoint(data));
}
