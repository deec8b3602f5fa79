//! Policy side: the camera-centric action space, the model contract, key-action labels, chunk and observation types, the H-VLA heads, backends and the runner.
