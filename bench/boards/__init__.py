"""Board adapters (see bench.boards.base for the interface): twin, qemu (STM32 issue), hardware."""
