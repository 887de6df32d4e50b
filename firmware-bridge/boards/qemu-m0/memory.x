/* QEMU's micro:bit machine: an nRF51822 (Cortex-M0), 256 KB of flash at 0, 16 KB of RAM. */
MEMORY {
    FLASH : ORIGIN = 0x00000000, LENGTH = 256K
    RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
