"""What every stage uses: one-line user errors, config checks, torch's threads, progress lines, distributions."""
