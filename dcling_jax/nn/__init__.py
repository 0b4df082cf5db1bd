"""Building blocks with no navigation knowledge: EfficientNet, transformer encoder, 1-D U-Net, convolution kernels."""
