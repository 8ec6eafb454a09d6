"""The image engine: N emulated STM32F042s running the real firmware image."""
