/* The flight-controller budget the program must fit, placed in the memory of QEMU's
   mps2-an500 (Cortex-M7): 256 KiB of code (ZBT SSRAM1 at 0, standing in for the flash of an
   STM32F7) and 256 KiB of RAM (SSRAM2 at 0x2000_0000, the SRAM of a Pixhawk 1). The linker
   fails when the program does not fit. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 256K
}
