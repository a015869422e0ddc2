# A plain (non-DroneCAN) CAN IMU profile: fixed frames, byte offsets, types, endianness, scale and offset.
# mav-ahrs run --can socketcan:can0 --can-profile params/can_plain_example.yaml
# mav-ahrs replay imu.log --can-profile params/can_plain_example.yaml
# value = raw * scale + bias   (SI after scaling: rad/s, m/s^2, gauss, s)
frames:
  - id: 0x100                 # 11-bit id (extended: true for 29-bit)
    fields:
      - {name: time_us, offset: 0, type: uint64, endian: little, scale: 1.0e-6}
  - id: 0x101
    fields:
      - {name: gyr_x, offset: 0, type: int16, endian: little, scale: 2.0e-4}
      - {name: gyr_y, offset: 2, type: int16, endian: little, scale: 2.0e-4}
      - {name: gyr_z, offset: 4, type: int16, endian: little, scale: 2.0e-4}
  - id: 0x102
    fields:
      - {name: acc_x, offset: 0, type: int16, endian: big, scale: 1.0e-3}
      - {name: acc_y, offset: 2, type: int16, endian: big, scale: 1.0e-3}
      - {name: acc_z, offset: 4, type: int16, endian: big, scale: 1.0e-3}
  - id: 0x103
    fields:
      - {name: mag_x, offset: 0, type: int16, endian: little, scale: 1.0e-4}
      - {name: mag_y, offset: 2, type: int16, endian: little, scale: 1.0e-4}
      - {name: mag_z, offset: 4, type: int16, endian: little, scale: 1.0e-4}
gyro: [gyr_x, gyr_y, gyr_z]   # body FRD, rad/s
accel: [acc_x, acc_y, acc_z]  # body FRD, m/s^2
mag: [mag_x, mag_y, mag_z]    # body FRD, gauss (optional)
sample_frame: 0x102           # this frame completes one IMU sample
time:
  source: field               # field (a timestamp in a frame) | receive (the frame's receive time)
  field: time_us
