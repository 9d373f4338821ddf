"""`gsdata rig probe` through a pyusb backend that presents devices (no hardware here)."""

from __future__ import annotations

import array
from types import SimpleNamespace

import usb.backend

from capture.usb import list_cameras, probe

STRINGS = {1: "Acme Vision", 2: "U3V-12MP", 3: None}


class PresentingBackend(usb.backend.IBackend):
    """Answers pyusb's descriptor queries for a fixed list of devices."""

    def __init__(self, devices: list[dict]):
        self.devices = devices

    def enumerate_devices(self):
        return iter(range(len(self.devices)))

    def get_device_descriptor(self, dev):
        d = self.devices[dev]
        return SimpleNamespace(bLength=18, bDescriptorType=1, bcdUSB=0x0300, bDeviceClass=d["device_class"],
                               bDeviceSubClass=2, bDeviceProtocol=1, bMaxPacketSize0=9, idVendor=d["vid"],
                               idProduct=d["pid"], bcdDevice=0x0100, iManufacturer=1, iProduct=2,
                               iSerialNumber=3 if d["serial"] else 0, bNumConfigurations=1, address=dev + 4,
                               bus=2, port_number=dev + 1, port_numbers=(dev + 1,), speed=5)

    def get_configuration_descriptor(self, dev, config):
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32,
                               bNumInterfaces=len(self.devices[dev]["interfaces"]),
                               bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=200,
                               extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if alt > 0 or intf >= len(self.devices[dev]["interfaces"]):
            raise IndexError("no such interface or alternate setting")  # how pyusb learns the count
        cls, sub, proto = self.devices[dev]["interfaces"][intf]
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=intf, bAlternateSetting=0,
                               bNumEndpoints=0, bInterfaceClass=cls, bInterfaceSubClass=sub,
                               bInterfaceProtocol=proto, iInterface=0, extra_descriptors=[])

    def open_device(self, dev):
        return dev

    def close_device(self, handle):
        pass

    def get_configuration(self, handle):
        return 1

    def ctrl_transfer(self, handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        index = wValue & 0xFF
        if index == 0:
            payload = bytes([4, 3, 0x09, 0x04])  # language ids: en-US
        else:
            text = self.devices[handle]["serial"] if index == 3 else STRINGS[index]
            encoded = text.encode("utf-16-le")
            payload = bytes([2 + len(encoded), 3]) + encoded
        n = min(len(data), len(payload))
        data[:n] = array.array("B", payload[:n])
        return n


def u3v(serial: str) -> dict:
    # an interface of class 0xEF subclass 0x05: control, event and stream
    return {"vid": 0x2676, "pid": 0xBA02, "device_class": 0xEF, "serial": serial,
            "interfaces": [(0xEF, 0x05, 0), (0xEF, 0x05, 1), (0xEF, 0x05, 2)]}


def webcam() -> dict:
    return {"vid": 0x046D, "pid": 0x0825, "device_class": 0xEF, "serial": "WEB1",
            "interfaces": [(0x0E, 0x01, 0), (0x0E, 0x02, 0)]}


def test_only_usb3_vision_interfaces_count():
    backend = PresentingBackend([u3v("222200001"), webcam(), u3v("222200000")])
    cameras = list_cameras(backend)
    assert [c.serial for c in cameras] == ["222200000", "222200001"]
    assert cameras[0].manufacturer == "Acme Vision" and cameras[0].product == "U3V-12MP"
    assert cameras[0].vendor_id == 0x2676


def test_probe_lists_missing_and_unexpected():
    backend = PresentingBackend([u3v("222200000"), u3v("999900000")])
    result = probe(["222200000", "222200001"], backend)
    assert result.missing == ("222200001",)
    assert result.unexpected == ("999900000",)
    assert result.to_json()["connected"][0]["serial"] == "222200000"


def test_no_devices_means_none_connected():
    result = probe(["222200000"], PresentingBackend([]))
    assert result.connected == () and result.missing == ("222200000",)
