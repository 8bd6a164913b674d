"""What runs show: figures and reports, and TensorBoard logging."""
