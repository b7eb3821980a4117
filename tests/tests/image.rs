//! The `supervisor` executable, which every plant and agent of a run is, is linked at a fixed
//! address (`supervisor/build.rs`): an ELF `ET_EXEC`, not a position-independent `ET_DYN`
//! whose relocations each process would write into private pages of its own.

/// `e_type` of the ELF file at `path`.
fn elf_type(path: &std::path::Path) -> u16 {
    let bytes = std::fs::read(path).expect("the executable is readable");
    assert_eq!(
        &bytes[..4],
        b"\x7fELF",
        "{} is not an ELF file",
        path.display()
    );
    // `e_type` follows the 16 bytes of `e_ident`; x86-64 and aarch64 Linux are little-endian.
    u16::from_le_bytes([bytes[16], bytes[17]])
}

#[test]
fn the_supervisor_image_is_linked_at_a_fixed_address() {
    const ET_EXEC: u16 = 2;
    let supervisor = e2e::bin_dir().join("supervisor");
    assert_eq!(elf_type(&supervisor), ET_EXEC, "{}", supervisor.display());
}
