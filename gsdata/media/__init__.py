"""What every stage shares about media: sRGB transfer, WAV files, image / matte / PNG files, espeak-ng speech."""
