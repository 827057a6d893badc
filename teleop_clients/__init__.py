"""The two operator clients above the server: a headless aiortc operator and the real
page driven in headless Chromium (playwright-core with IWER's emulated Quest 3)."""
