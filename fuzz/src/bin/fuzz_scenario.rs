//! AFL++ harness: [`amcbf_fuzz::scenario`] on every input (`cargo xtask fuzz --only scenario`).

fn main() {
    afl::fuzz!(|data: &[u8]| amcbf_fuzz::scenario(data));
}
