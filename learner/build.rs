fn main() {
    s2s_native_build::link_libtorch();
}
