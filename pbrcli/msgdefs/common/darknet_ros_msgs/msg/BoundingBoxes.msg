Header header
Header image_header
darknet_ros_msgs/BoundingBox[] bounding_boxes
