//! AFL++ harness: [`amcbf_fuzz::qp`] on every input (`cargo xtask fuzz --only qp`).

fn main() {
    afl::fuzz!(|data: &[u8]| amcbf_fuzz::qp(data));
}
