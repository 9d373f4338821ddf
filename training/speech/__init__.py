"""The speech model (paper Sec. 4.2): audio -> lip, wrinkle and expression features -> mesh motion."""
