"""MC-dropout neural forecasters: LSTM encoder-decoder, 1D CNN, CNN-LSTM."""
