//! AFL++ harness: [`amcbf_fuzz::params`] on every input (`cargo xtask fuzz --only params`).

fn main() {
    afl::fuzz!(|data: &[u8]| amcbf_fuzz::params(data));
}
